"""The bus benchmark's paths on a real router process with real peer processes: every
message arrives on all four ways of doing it, and the ratios come from the same run."""

from __future__ import annotations

import signal
import uuid

import pytest

from coda.bench_speed import MODES, _router, closed_loop, get_roundtrip, pubsub
from coda.launcher import free_port


@pytest.fixture(scope="module")
def router():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    proc = _router(endpoint)
    yield endpoint
    proc.send_signal(signal.SIGINT)
    assert proc.wait(10) == 0


def _prefix() -> str:
    return f"bb-{uuid.uuid4().hex[:6]}"


def test_every_command_is_answered_by_its_state(router):
    out = closed_loop(router, _prefix(), 30)
    for mode in MODES:
        assert out[mode]["round_trips"] == 30 and out[mode]["median_us"] > 0
        assert out[mode]["p90_us"] >= out[mode]["median_us"]
    assert out["overhead_ratio"] == pytest.approx(
        out["coda"]["median_us"] / out["checked"]["median_us"]
    )
    assert out["unchecked_ratio"] == pytest.approx(
        out["coda"]["median_us"] / out["codec"]["median_us"]
    )
    assert out["transport_ratio"] == pytest.approx(
        out["coda"]["median_us"] / out["bytes"]["median_us"]
    )


@pytest.mark.parametrize("kind", ["hand_state", "antibodies"])
def test_streams_deliver_every_message(router, kind):
    out = pubsub(router, _prefix(), kind, 300, rounds=3)  # the peer signals after each 300th
    for m in MODES:
        assert out[m]["messages"] == 300 and len(out[m]["bursts_s"]) == 3
        # the sink's CPU is counted from its own readings, never negative, never nothing
        assert out[m]["sink_cpu_us_per_msg"] > 0 and out[m]["driver_cpu_us_per_msg"] > 0
    assert out["overhead_ratio"] == pytest.approx(
        out["coda"]["cpu_us_per_msg"] / out["checked"]["cpu_us_per_msg"]
    )
    # decoding costs the sink more CPU than moving bytes nobody decodes
    assert out["codec"]["sink_cpu_us_per_msg"] > out["bytes"]["sink_cpu_us_per_msg"]


def test_gets_are_answered(router):
    out = get_roundtrip(router, _prefix(), 20)
    assert all(out[m]["gets"] == 20 for m in MODES)
    assert out["overhead_ratio"] > 0
