"""Which evaluator owns a batch: rendezvous hashing over the live evaluators.

Every evaluator sees every batch; only the owner works on it. When an owner's liveliness token
goes away before its repertoire appeared, ownership moves to the next in the ranking, so a
batch is never done twice while its owner lives and never dropped when it stops.
"""

from __future__ import annotations

import hashlib


def owner(batch_id: str, live: list[str]) -> str | None:
    if not live:
        return None
    return max(live, key=lambda inst: hashlib.sha1(f"{inst}|{batch_id}".encode()).digest())
