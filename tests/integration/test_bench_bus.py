"""The bus benchmark's three paths on a real router process: every message arrives, on both
sides of the comparison, and the ratios are computed from the same run."""

from __future__ import annotations

import signal
import uuid

import pytest

from coda.bench_speed import _router, get_roundtrip, pingpong, pubsub
from coda.launcher import free_port


@pytest.fixture(scope="module")
def router():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    proc = _router(endpoint)
    yield endpoint
    proc.send_signal(signal.SIGINT)
    assert proc.wait(10) == 0


def test_round_trips_are_answered_on_both_paths(router):
    out = pingpong(router, f"bb-{uuid.uuid4().hex[:6]}", 40)
    for mode in ("raw", "coda"):
        assert out[mode]["round_trips"] == 40 and out[mode]["median_us"] > 0
        assert out[mode]["p90_us"] >= out[mode]["median_us"]
    assert out["overhead_ratio"] == pytest.approx(
        out["coda"]["median_us"] / out["raw"]["median_us"]
    )


@pytest.mark.parametrize("kind", ["hand_state", "antibodies"])
def test_streams_deliver_every_message(router, kind):
    out = pubsub(router, f"bb-{uuid.uuid4().hex[:6]}", kind, 60)
    assert out["raw"]["messages"] == out["coda"]["messages"] == 60
    assert out["overhead_ratio"] > 0


def test_gets_are_answered(router):
    out = get_roundtrip(router, f"bb-{uuid.uuid4().hex[:6]}", 20)
    assert out["raw"]["gets"] == out["coda"]["gets"] == 20
    assert out["overhead_ratio"] > 0
