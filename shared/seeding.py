"""Seeds from what was demonstrated, never from ids or clocks: the same demonstration gives
the same clones, trials and grasp on every run and in every process (antigen ids carry a
random part, to stay unique across glove restarts, so they cannot be the seed)."""

from __future__ import annotations

import zlib

import numpy as np


def demonstration_seed(
    posture: np.ndarray, object_spec: str | None, base: int = 0, purpose: str = ""
) -> int:
    """A 31-bit seed from the posture's values, the object, a base seed and what it is for
    (so that, say, the clones and the grasp placement do not share one stream)."""
    data = np.ascontiguousarray(np.asarray(posture, dtype=np.float64)).tobytes()
    digest = zlib.crc32(f"{object_spec or ''}|{purpose}".encode(), zlib.crc32(data))
    return (base * 1_000_003 + digest) % (2**31)
