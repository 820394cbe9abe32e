"""The bus side of a hand for the trainer: servo commands out, the answering state back,
scene queries (place, lift, open). A serial bridge to a real hand serves the same keys."""

from __future__ import annotations

import queue
import time

import numpy as np
import zenoh

from shared import codec, schemas
from shared.keys import Keys


class HandError(RuntimeError):
    """The hand did not answer in time, or refused what it was asked."""


class ObjectRefused(HandError):
    """The hand refused the object itself (a spec it cannot place: too wide for the open
    hand): every hand would, so asking again, or another hand, cannot help."""


class HandLink:
    """Commands, states and scene queries for one hand id."""

    def __init__(
        self, session: zenoh.Session, keys: Keys, hand: str, sender: str, timeout: float = 5.0
    ):
        self.session, self.keys, self.hand, self.sender = session, keys, hand, sender
        self.timeout = timeout
        self.states: queue.SimpleQueue = queue.SimpleQueue()  # C-level: cheapest hand-off
        self.seq = int(time.time() * 1000) % 1_000_000_000
        self._sub = session.declare_subscriber(keys.hand_state(hand), self._on_state)
        self._cmd = session.declare_publisher(
            keys.hand_cmd(hand),
            congestion_control=zenoh.CongestionControl.BLOCK,
            encoding=codec.MSGPACK,
        )

    def _on_state(self, sample: zenoh.Sample) -> None:
        try:
            self.states.put(schemas.parse(sample.payload.to_bytes(), "hand_state"))
        except schemas.MessageError:
            pass

    def close(self) -> None:
        self._sub.undeclare()
        self._cmd.undeclare()

    def scene(self, action: str, **fields) -> dict:
        request = schemas.make("scene", action=action, **fields)
        for reply in self.session.get(
            self.keys.hand_scene(self.hand),
            payload=codec.encode(request),
            encoding=codec.MSGPACK,
            timeout=self.timeout,
        ):
            if reply.ok is not None:
                return schemas.parse(reply.ok.payload.to_bytes(), "scene_reply")["result"]
            reason, refused = schemas.error_of(reply.err.payload.to_bytes())
            error = ObjectRefused if refused == schemas.MessageError.OBJECT else HandError
            raise error(f"hand {self.hand!r} refused {action}: {reason}")
        raise HandError(f"hand {self.hand!r} gave no reply to {action} within {self.timeout} s")

    def command(self, angles: np.ndarray, force_limit: np.ndarray | None = None) -> dict:
        """Send one command and return the state that answers it."""
        self.seq += 1
        msg = schemas.make(
            "hand_cmd",
            seq=self.seq,
            angles_deg=np.asarray(angles, float),
            force_limit_n=force_limit,
            sender=self.sender,
        )
        self._cmd.put(codec.encode(msg))
        deadline = time.monotonic() + self.timeout
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise HandError(
                    f"hand {self.hand!r} sent no state for command {self.seq} "
                    f"within {self.timeout} s"
                )
            try:
                state = self.states.get(timeout=left)
            except queue.Empty:
                continue
            if state["cmd_seq"] == self.seq:
                return state

