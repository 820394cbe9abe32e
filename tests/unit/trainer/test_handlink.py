"""A hand's error reply read as a reason, whatever sent it (services/trainer/handlink.py)."""

from __future__ import annotations

from types import SimpleNamespace

from services.trainer.handlink import _reason
from shared import codec, schemas


def _err(raw: bytes):
    return SimpleNamespace(payload=SimpleNamespace(to_bytes=lambda: raw))


def test_a_services_error_reply_gives_its_reason():
    msg = schemas.make("error", service="hand-bridge", reason="hand on /dev/x sent no reading",
                       t=0.0)
    assert _reason(_err(codec.encode(msg))) == "hand on /dev/x sent no reading"


def test_zenohs_own_timeout_reply_is_a_reason_not_a_crash():
    # a queryable that took longer than the get's timeout: Zenoh answers b"Timeout"
    assert _reason(_err(b"Timeout")) == "Timeout"
    assert _reason(_err(b"")) == "no reason given"
