"""Forgetting: contraction and homeostasis of memory (chapter Table 2; Table 1 "unused data is
deleted"; section 4: memory "forgetting information with little use").

Rule, deterministic given `now`:

    reference = min(max_strength, 1 + recall_boost * recall_count + success_boost * successes)
    idle      = max(0, now - last_used)        # last use: creation, recall or stored outcome
    strength  = reference                                   if idle <= horizon
              = reference * 2 ** (-(idle - horizon) / half_life)   otherwise
    forgotten when strength < floor

So a class never recalled is forgotten after horizon + half_life * log2(1 / floor) of disuse
(30 d + 7 d * 2 = 44 d with the defaults); every recall both resets the idle time and raises
the reference, so often-used classes last longer (up to 30 d + 7 d * 4 = 58 d at the cap).
Past `max_classes`, the weakest classes are removed as well (homeostasis). `successes` counts
the class's successful responses (primary, secondary or matured): repeated successes strengthen
it, so a class that works outlives one that is merely recalled.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from typing import Any

from services.memory.recall import MemoryConfig


def reference_strength(recall_count: int, config: MemoryConfig, successes: int = 0) -> float:
    return min(
        config.max_strength,
        1.0
        + config.recall_boost * max(0, int(recall_count))
        + config.success_boost * max(0, int(successes)),
    )


def strength(
    last_used: float, recall_count: int, now: float, config: MemoryConfig, successes: int = 0
) -> float:
    """Strength of a class at `now` (see the module rule)."""
    ref = reference_strength(recall_count, config, successes)
    idle = max(0.0, float(now) - float(last_used))
    past = idle - config.forget_horizon_s
    if past <= 0:
        return ref
    return ref * math.exp(-config.decay_rate * past)


def time_to_forget(recall_count: int, config: MemoryConfig) -> float:
    """Seconds of disuse after which a class with this many recalls is forgotten."""
    ref = reference_strength(recall_count, config)
    return config.forget_horizon_s + math.log(ref / config.strength_floor) / config.decay_rate


def plan(
    usage: Iterable[Mapping[str, Any]], now: float, config: MemoryConfig
) -> tuple[list[str], dict[str, float]]:
    """Which classes to forget at `now`, and the strength of those kept.

    `usage` rows carry id, last_used, recall_count (MemoryStore.usage()). Decayed classes go
    first; if more than `max_classes` remain, the weakest (then least recently used, then
    oldest id) go too.
    """
    rows = [
        (
            str(u["id"]),
            float(u["last_used"]),
            int(u["recall_count"]),
            int(u.get("success_count") or 0),
        )
        for u in usage
    ]
    strengths = {cid: strength(last, count, now, config, ok) for cid, last, count, ok in rows}
    removed = [r[0] for r in rows if strengths[r[0]] < config.strength_floor]
    kept = [(r[0], r[1]) for r in rows if strengths[r[0]] >= config.strength_floor]
    excess = len(kept) - config.max_classes
    if excess > 0:
        order = sorted(kept, key=lambda r: (strengths[r[0]], r[1], r[0]))
        removed += [cid for cid, _ in order[:excess]]
    gone = set(removed)
    return sorted(gone), {cid: s for cid, s in strengths.items() if cid not in gone}
