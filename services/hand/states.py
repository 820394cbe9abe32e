"""A hand's `hand_state` messages, one numbering per hand: the simulator's service and the
real hand's bridge send the same message."""

from __future__ import annotations

import numpy as np

from shared import schemas


class StateSender:
    """Numbers and sends a hand's states; `cmd_seq` is the command the next one answers
    (-1: none, as after a scene action), `object` the object placed."""

    def __init__(self, svc, hand_id: str):
        self.hand_id = hand_id
        self.seq, self.cmd_seq, self.object = 0, -1, None
        self._send = svc.publisher(svc.keys.hand_state(hand_id), block=False)

    def send(self, t: float, flex_deg, fsr_n, palm_force_n: float, stalled) -> None:
        self.seq += 1
        self._send(
            schemas.make(
                "hand_state",
                hand=self.hand_id,
                seq=self.seq,
                cmd_seq=self.cmd_seq,
                t=t,
                flex_deg=np.asarray(flex_deg, float),
                fsr_n=np.asarray(fsr_n, float),
                palm_force_n=float(palm_force_n),
                stalled=np.asarray(stalled, bool),
                object=self.object,
            )
        )
