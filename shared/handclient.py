"""Grasp trials on the live hand simulators, over the bus (evaluator, trainer, benchmark).

A batch is split over every hand whose liveliness token is up, one get per hand, issued at
once so that the simulators work in parallel; a chunk whose hand gives no reply (it stopped,
or timed out) is sent again to the hands live by then, with backoff, until the batch's
deadline: a hand restarting or a router outage of seconds delays a batch, never drops it.
A round in which every hand refuses its chunk (an error reply: an object it cannot build, a
bad request) ends the batch at once with TrialError naming the reason, since asking again
would get the same answer until the deadline.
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
    return session.get(
        keys.hand_trial(hand),
        payload=codec.encode(request),
        encoding=codec.MSGPACK,
        timeout=timeout,
    )


def run_trials(
    session: zenoh.Session,
    keys: Keys,
    object_spec: str,
    postures: np.ndarray,
    seeds: np.ndarray,
    jitter_m: float = schemas.PLACEMENT_JITTER_M,
    timeout: float = 120.0,
    deadline_s: float | None = None,
    backoff: tuple[float, float] = (0.2, 2.0),
) -> list[dict]:
    """One trial result dict per posture, in order. Unanswered chunks are retried over the
    live hands, waiting backoff[0] doubling to backoff[1] between rounds, until deadline_s
    (default: timeout) has passed; TrialError then says how many trials no hand ran."""
    postures = np.asarray(postures, dtype=np.float64).reshape(-1, 5, 2)
    seeds = np.asarray(seeds, dtype=np.int64).reshape(-1)
    results: list[dict | None] = [None] * len(postures)
    todo = list(range(len(postures)))
    deadline = time.monotonic() + (timeout if deadline_s is None else deadline_s)

    def request(idx: np.ndarray) -> dict:
        return schemas.make(
            "trial_request",
            object=object_spec,
            postures=postures[idx],
            seeds=seeds[idx],
            jitter_m=float(jitter_m),
        )

    wait, attempt = backoff[0], 0
    while todo:
        left = deadline - time.monotonic()
        if attempt and left <= 0:
            break
        attempt += 1
        left = min(timeout, max(left, 0.5))
        hands = live_instances(session, keys, "hand", timeout=min(2.0, left))
        waiting = []
        if hands:  # at most MAX_TRIALS_PER_REQUEST to a hand at once; the rest next round
            cut = len(hands) * schemas.MAX_TRIALS_PER_REQUEST
            todo, waiting = todo[:cut], todo[cut:]
            todo = _one_round(session, keys, hands, todo, request, results, left, attempt)
        if waiting and not todo:  # all answered: the next round at once, no backoff
            todo = waiting
            continue
        todo += waiting
        if todo:
            pause = min(wait, max(deadline - time.monotonic(), 0.0))
            if not hands:
                log.warning("no live hand for %d trials; retrying in %.1f s", len(todo), pause)
            time.sleep(pause)
            wait = min(wait * 2, backoff[1])
    if todo:
        raise TrialError(
            f"no live hand simulator ran {len(todo)} of {len(postures)} trials "
            f"in {attempt} attempt(s) before the deadline"
        )
    return results  # type: ignore[return-value]


def _one_round(session, keys, hands, todo, request, results, timeout, attempt) -> list[int]:
    """Send the outstanding trials to the live hands at once; the indices none answered."""
    chunks = [c for c in np.array_split(np.array(todo), len(hands)) if len(c)]
    pending = []
    for hand, idx in zip(hands, chunks):
        try:
            pending.append((hand, idx, _ask(session, keys, hand, request(idx), timeout)))
        except zenoh.ZError as exc:  # the session lost its router as the get went out
            log.warning("could not ask hand %r for trials: %s", hand, exc)
            pending.append((hand, idx, ()))
    failed: list[int] = []
    refused: list[str] = []  # the reasons given
    refusing: set[str] = set()  # the hands that gave only refusals
    for hand, idx, replies in pending:
        said = len(refused)
        got = claimed_results(keys, hand, replies, refused)
        if got is None and len(refused) > said:
            refusing.add(hand)
        if got is None or len(got) != len(idx):
            log.warning(
                "hand %r did not answer %d trials (attempt %d); retrying elsewhere",
                hand,
                len(idx),
                attempt,
            )
            failed.extend(int(i) for i in idx)
            continue
        for i, result in zip(idx, got):
            results[int(i)] = dict(result, hand=hand)
    if pending and len(refusing) == len(pending):  # a bad request: asking again cannot help
        raise TrialError(f"every live hand refused the trials: {refused[0]}")
    return failed


def claimed_results(
    keys: Keys, hand: str, replies, refused: list[str] | None = None
) -> list[dict] | None:
    """The trial results of `hand` from the replies to a get on its trial key, or None.

    A reply counts only when it comes from that hand's own key (`hand/<id>/trial`) and
    its message names that hand: a queryable on `hand/*/trial` (a forged hand, or one
    serving another's id) is not taken for it. Answers from two different repliers are
    ambiguous: none is taken, the chunk goes to another round (and the warning names both)."""
    want = keys.hand_trial(hand)
    found: dict[str, list[dict]] = {}
    for reply in replies:
        if reply.ok is None:
            reason = schemas.error_of(reply.err.payload.to_bytes())[0]
            log.warning("hand %r refused trials: %s", hand, reason)
            if refused is not None:
                refused.append(f"hand {hand!r}: {reason}")
            continue
        key = str(reply.ok.key_expr)
        try:
            msg = schemas.parse(reply.ok.payload.to_bytes(), "trial_reply")
        except schemas.MessageError as exc:
            log.warning("hand %r sent a bad trial reply: %s", hand, exc)
            continue
        if key != want or msg["hand"] != hand:
            log.warning(
                "ignored trial results for hand %r from key %s claiming hand %r",
                hand,
                key,
                msg["hand"],
            )
            continue
        found[_replier(reply)] = msg["results"]
    if len(found) > 1:
        log.warning(
            "hand %r: trial results from %d repliers (%s); taking none",
            hand,
            len(found),
            ", ".join(sorted(found)),
        )
        return None
    return next(iter(found.values()), None)


def _replier(reply: zenoh.Reply) -> str:
    try:
        return str(reply.replier_id)
    except Exception:  # no replier id (an older zenoh): one replier as far as we can tell
        return "?"

