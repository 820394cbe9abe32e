"""The one codec: msgpack maps, numpy arrays as raw bytes with dtype and shape (DESIGN §3).

Arrays never travel as Python lists: a batch of 1e5 antibodies is one buffer, not 1e6 floats.
"""

from __future__ import annotations

import re
from typing import Any

import msgpack
import numpy as np

MAX_MESSAGE_BYTES = 8 * 1024 * 1024
# The encoding every put, reply and query payload carries, so that third-party tools (zenoh
# CLIs, the REST plugin) decode it; JSON for memory's `?format=json` replies.
MSGPACK = "application/msgpack"
JSON = "application/json"
_ND = "__nd__"
_ALLOWED_KINDS = set("biuf")


class CodecError(ValueError):
    """A payload that is not a CODA message; the message says why."""


def _default(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        if obj.dtype.kind not in _ALLOWED_KINDS:
            raise TypeError(f"cannot encode array of dtype {obj.dtype}")
        arr = obj if obj.flags.c_contiguous else obj.copy(order="C")
        return {_ND: True, "dtype": arr.dtype.str, "shape": list(arr.shape), "data": arr.tobytes()}
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, (set, frozenset, tuple)):
        return list(obj)
    raise TypeError(f"cannot encode {type(obj).__name__}")


_DTYPES: dict[str, np.dtype] = {}  # dtype strings seen, so arrays decode without re-parsing


# What np.dtype may be asked to parse: byte order, a number or boolean kind, an item size. The
# text comes off the bus: a long structured dtype string would keep np.dtype busy for seconds.
_DTYPE_TEXT = re.compile(r"[<>|=]?(b1|[iu][1248]|f[248])")


def _dtype(text: Any) -> np.dtype:
    dtype = _DTYPES.get(text) if isinstance(text, str) else None
    if dtype is None:
        if not isinstance(text, str) or not _DTYPE_TEXT.fullmatch(text):
            shown = repr(text) if len(repr(text)) <= 40 else f"{repr(text)[:37]}..."
            raise CodecError(
                f"array dtype {shown} is not allowed (numbers and booleans only, as '<f8')"
            )
        dtype = np.dtype(text)
        if len(_DTYPES) < 64:
            _DTYPES[text] = dtype
    return dtype


def _hook(obj: dict) -> Any:
    if _ND not in obj:
        return obj
    if obj[_ND] is not True:
        raise CodecError(f"malformed array: {_ND!r} must be true")
    try:
        dtype = _dtype(obj["dtype"])
        shape = tuple(int(s) for s in obj["shape"])
        data = obj["data"]
    except (KeyError, TypeError, ValueError) as exc:
        raise CodecError(f"malformed array: {exc}") from None
    if not isinstance(data, bytes):
        raise CodecError("array data must be bytes")
    size = dtype.itemsize
    for s in shape:
        if s < 0:
            size = -1
            break
        size *= s
    if size != len(data):
        raise CodecError(
            f"array of shape {shape} and dtype {dtype} does not match {len(data)} bytes"
        )
    return np.frombuffer(data, dtype=dtype).reshape(shape).copy()


def encode(message: dict) -> bytes:
    """TypeError on what cannot travel, a map carrying the array marker key included: it
    would come back as an array, or as an error."""
    _check_marker(message)
    return msgpack.packb(message, default=_default, use_bin_type=True)


def _check_marker(obj: Any) -> None:
    if isinstance(obj, dict):
        if _ND in obj:
            raise TypeError(f"the key {_ND!r} is reserved for arrays; rename it")
        obj = obj.values()
    for value in obj:
        if isinstance(value, (dict, list, tuple)):
            _check_marker(value)


def decode(payload: bytes, max_bytes: int = MAX_MESSAGE_BYTES) -> dict:
    """Bytes to a message map; CodecError on anything that is not one."""
    if len(payload) > max_bytes:
        raise CodecError(f"message of {len(payload)} bytes exceeds the {max_bytes}-byte limit")
    try:
        obj = msgpack.unpackb(payload, object_hook=_hook, raw=False, strict_map_key=True)
    except CodecError:
        raise
    except msgpack.StackError:  # it carries no text of its own
        raise CodecError("not msgpack: StackError: nested too deeply") from None
    except Exception as exc:  # msgpack raises many types on garbage
        raise CodecError(f"not msgpack: {type(exc).__name__}: {exc}") from None
    if not isinstance(obj, dict):
        raise CodecError(f"message must be a map, got {type(obj).__name__}")
    return obj


def to_jsonable(obj: Any) -> Any:
    """Arrays to lists, bytes to hex, for printing replies as JSON."""
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, bytes):
        return obj.hex()
    if isinstance(obj, float) and obj != obj:
        return None
    return obj
