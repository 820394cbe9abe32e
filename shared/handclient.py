"""Grasp trials on the live hand simulators, over the bus (evaluator, trainer, benchmark).

A batch is split over every hand whose liveliness token is up, one get per hand, issued at
once so that the simulators work in parallel; a chunk whose hand gives no reply (it stopped,
or timed out) is sent again to the hands still alive, so no posture is dropped.
"""

from __future__ import annotations

import logging
import time

import numpy as np
import zenoh

from shared import codec, schemas
from shared.keys import Keys

log = logging.getLogger("coda")


class TrialError(RuntimeError):
    """No hand could run the trials."""


def live_instances(
    session: zenoh.Session, keys: Keys, service: str, timeout: float = 2.0
) -> list[str]:
    """Ids of live instances of a service, from their liveliness tokens, sorted."""
    ids = set()
    for reply in session.liveliness().get(keys.alive_all(service), timeout=timeout):
        if reply.ok is not None:
            ids.add(keys.alive_instance(str(reply.ok.key_expr))[1])
    return sorted(ids)


def _ask(session: zenoh.Session, keys: Keys, hand: str, request: dict, timeout: float):
    return session.get(keys.hand_trial(hand), payload=codec.encode(request), timeout=timeout)


def run_trials(
    session: zenoh.Session,
    keys: Keys,
    object_spec: str,
    postures: np.ndarray,
    seeds: np.ndarray,
    jitter_m: float = 0.005,
    timeout: float = 120.0,
    attempts: int = 3,
) -> list[dict]:
    """One trial result dict per posture, in order; TrialError when no hand answers."""
    postures = np.asarray(postures, dtype=np.float64).reshape(-1, 5, 2)
    seeds = np.asarray(seeds, dtype=np.int64).reshape(-1)
    results: list[dict | None] = [None] * len(postures)
    todo = list(range(len(postures)))
    for attempt in range(attempts):
        if not todo:
            break
        hands = live_instances(session, keys, "hand")
        if not hands:
            time.sleep(0.5)
            continue
        chunks = [c for c in np.array_split(np.array(todo), len(hands)) if len(c)]
        pending = []
        for hand, idx in zip(hands, chunks):
            request = schemas.make(
                "trial_request",
                object=object_spec,
                postures=postures[idx],
                seeds=seeds[idx],
                jitter_m=float(jitter_m),
            )
            pending.append((hand, idx, _ask(session, keys, hand, request, timeout)))
        failed: list[int] = []
        for hand, idx, replies in pending:
            got = None
            for reply in replies:
                if reply.ok is None:
                    log.warning("hand %s refused trials: %s", hand, _err_text(reply))
                    continue
                try:
                    got = schemas.parse(reply.ok.payload.to_bytes(), "trial_reply")["results"]
                except schemas.MessageError as exc:
                    log.warning("hand %s sent a bad trial reply: %s", hand, exc)
            if got is None or len(got) != len(idx):
                log.warning(
                    "hand %s did not answer %d trials (attempt %d); retrying elsewhere",
                    hand,
                    len(idx),
                    attempt + 1,
                )
                failed.extend(int(i) for i in idx)
                continue
            for i, result in zip(idx, got):
                results[int(i)] = dict(result, hand=hand)
        todo = failed
    if todo:
        raise TrialError(f"no live hand simulator ran {len(todo)} of {len(postures)} trials")
    return results  # type: ignore[return-value]


def _err_text(reply: zenoh.Reply) -> str:
    try:
        return str(codec.decode(reply.err.payload.to_bytes()).get("reason"))
    except Exception:
        return "unknown error"
