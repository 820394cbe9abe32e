"""The hand simulator as a service: command in, state out; trial batches; bad commands."""

from __future__ import annotations

import dataclasses
import queue
import time

import numpy as np
import pytest
import zenoh

from coda.client import Client, ClientError
from shared import codec, handclient, schemas


def test_commands_states_trials_and_rejections(procs):
    procs.service("hand", "hand-a", "--rate", "10")
    keys = procs.bus().keys
    states: queue.Queue = queue.Queue()
    errors: queue.Queue = queue.Queue()
    with Client(procs.bus()) as client:
        client.wait_alive({"hand": 1}, 30)
        s = client.session
        s.declare_subscriber(
            keys.hand_state("hand-a"),
            lambda x: states.put(schemas.parse(x.payload.to_bytes(), "hand_state")),
        )
        s.declare_subscriber(
            keys.errors("hand"), lambda x: errors.put(codec.decode(x.payload.to_bytes()))
        )

        # steady-rate state, without any command
        first = states.get(timeout=5)
        assert first["hand"] == "hand-a" and first["flex_deg"].shape == (5,)

        # a scene, then a command answered by a state carrying its sequence number
        reply = client.query(
            keys.hand_scene("hand-a"),
            payload=codec.encode(
                schemas.make("scene", action="place", object="cube:0.05", seed=1, jitter_m=0.0)
            ),
        )
        assert reply[0]["ok"], reply
        s.put(
            keys.hand_cmd("hand-a"),
            codec.encode(
                schemas.make("hand_cmd", seq=7, angles_deg=np.full(5, 45.0), settle_s=0.5)
            ),
        )
        deadline = time.monotonic() + 10
        while True:
            st = states.get(timeout=max(0.1, deadline - time.monotonic()))
            if st["cmd_seq"] == 7:
                break
        assert np.all(st["flex_deg"] > 10.0), st["flex_deg"]

        # a trial batch in one query
        postures = np.array([[[5.0, 2.0]] * 5, [[60.0, 3.0]] * 5])
        request = schemas.make(
            "trial_request",
            object="cube:0.05",
            postures=postures,
            seeds=np.array([0, 1]),
            jitter_m=0.005,
        )
        reply = client.query(keys.hand_trial("hand-a"), payload=codec.encode(request), timeout=60)
        results = reply[0]["value"]["results"]
        assert len(results) == 2 and results[0]["success"] is False
        for field in ("success", "damage", "flex_deg", "fsr_n", "peak_force_n", "lift_m", "slip_m"):
            assert field in results[1]

        # bad commands: rejected on the errors key, the simulator keeps running
        bad = [
            codec.encode(
                dict(
                    schemas.make("hand_cmd", seq=8, angles_deg=np.zeros(5)),
                    angles_deg=np.array([0, 0, 0, 0, np.nan]),
                )
            ),
            codec.encode(
                dict(
                    schemas.make("hand_cmd", seq=9, angles_deg=np.zeros(5)),
                    angles_deg=np.full(5, 500.0),
                )
            ),
            codec.encode(
                dict(
                    schemas.make("hand_cmd", seq=10, angles_deg=np.zeros(5)), angles_deg=np.zeros(4)
                )
            ),
            b"not a message",
        ]
        for payload in bad:
            s.put(
                keys.hand_cmd("hand-a"), payload, congestion_control=zenoh.CongestionControl.BLOCK
            )
        reasons = [errors.get(timeout=5)["reason"] for _ in bad]
        assert any("NaN" in r for r in reasons) and any("above" in r for r in reasons)
        assert any("shape" in r for r in reasons) and any("msgpack" in r for r in reasons)
        bad_trial = client.query(keys.hand_trial("hand-a"), payload=b"junk")
        assert bad_trial[0]["ok"] is False
        n = schemas.MAX_TRIALS_PER_REQUEST + 1  # hours of one hand: refused before any runs
        hours = schemas.make("trial_request", object="cube:0.05",
                             postures=np.repeat(postures[:1], n, axis=0),
                             seeds=np.arange(n), jitter_m=0.005)
        t0 = time.monotonic()
        too_many = client.query(keys.hand_trial("hand-a"), payload=codec.encode(hours))[0]
        assert too_many["ok"] is False and time.monotonic() - t0 < 10
        assert f"{n} trials in one request (at most" in too_many["value"]["reason"]
        # an object no hand can build: the batch ends at once, naming the hand's reason
        t0 = time.monotonic()
        with pytest.raises(handclient.TrialError, match="doesnotexist.obj' not found"):
            handclient.run_trials(s, keys, "mesh:doesnotexist.obj@1", postures,
                                  np.array([0, 1]), timeout=60)
        assert time.monotonic() - t0 < 20  # not the 60 s deadline's retries
        # a key nothing serves is said so at once, not as a 30 s wait that never happened
        t0 = time.monotonic()
        with pytest.raises(ClientError, match="nothing answers .*/nosuch: no service serves"):
            client.query(f"{keys.prefix}/nosuch", timeout=30)
        assert time.monotonic() - t0 < 10
        # a mistyped --prefix: no service at all under it, which is what the error says
        with Client(dataclasses.replace(procs.bus(), prefix="nosuch")) as elsewhere:
            with pytest.raises(ClientError, match="no service is live under prefix 'nosuch'"):
                elsewhere.query("nosuch/memory/stats", timeout=30)
        assert client.alive("hand") == [("hand", "hand-a")]
        s.put(
            keys.hand_cmd("hand-a"),
            codec.encode(schemas.make("hand_cmd", seq=11, angles_deg=np.zeros(5))),
        )
        while states.get(timeout=5)["cmd_seq"] != 11:
            pass
    assert procs.stop("hand-a") == 0
