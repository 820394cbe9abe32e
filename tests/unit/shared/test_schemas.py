"""Every message is validated on arrival; each kind of fault names the field at fault."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from shared import codec, ranges, schemas
from shared.schemas import MessageError


def antigen(**over):
    msg = dict(
        schema="antigen",
        v=1,
        antigen_id="g-1",
        glove="g",
        seq=0,
        t=1.0,
        posture=np.array([[40.0, 2.0]] * 5),
        object="cube:0.05",
    )
    msg.update(over)
    return msg


def test_a_valid_message_passes_and_round_trips():
    back = schemas.parse(
        codec.encode(
            schemas.make(
                "antigen", **{k: v for k, v in antigen().items() if k not in ("schema", "v")}
            )
        ),
        "antigen",
    )
    np.testing.assert_array_equal(back["posture"], antigen()["posture"])


@pytest.mark.parametrize(
    "over, field, why",
    [
        ({"posture": np.full((5, 2), np.nan)}, "antigen.posture", "NaN"),
        ({"posture": np.zeros((4, 2))}, "antigen.posture", "shape"),
        ({"posture": np.zeros(10)}, "antigen.posture", "shape"),
        ({"posture": [[0, 0]] * 5}, "antigen.posture", "expected an array"),
        ({"posture": np.array([[400.0, 1.0]] * 5)}, "antigen.posture", "above"),
        ({"posture": np.array([[40.0, -1.0]] * 5)}, "antigen.posture", "below"),
        ({"posture": np.zeros((5, 2), dtype=bool)}, "antigen.posture", "dtype"),
        ({"seq": -1}, "antigen.seq", "below"),
        ({"seq": "3"}, "antigen.seq", "integer"),
        ({"t": float("inf")}, "antigen.t", "finite"),
        ({"antigen_id": ""}, "antigen.antigen_id", "empty"),
        ({"antigen_id": 5}, "antigen.antigen_id", "text"),
        ({"object": "blob:1"}, "antigen.object", "unknown shape"),
        ({"glove": "x" * 1000}, "antigen.glove", "an id of 1000 characters"),
        ({"antigen_id": "a-1\n[router] denied: FORGED"}, "antigen.antigen_id", "control"),
        ({"glove": "my glove"}, "antigen.glove", "a space or a control character"),
        ({"person": "alice\r\n"}, "antigen.person", "control character"),
    ],
)
def test_each_fault_names_the_field(over, field, why):
    with pytest.raises(MessageError, match=f"{field}.*{why}"):
        schemas.validate(antigen(**over), "antigen")


def test_missing_field_is_named():
    msg = antigen()
    del msg["posture"]
    with pytest.raises(MessageError, match="antigen.posture: missing"):
        schemas.validate(msg, "antigen")


def test_wrong_schema_and_version():
    with pytest.raises(MessageError, match="schema: expected 'antigen', got 'recall'"):
        schemas.validate(antigen(schema="recall"), "antigen")
    with pytest.raises(MessageError, match="version 9"):
        schemas.validate(antigen(v=9), "antigen")


def test_garbage_and_oversize_payloads():
    with pytest.raises(MessageError, match="not msgpack"):
        schemas.parse(b"\xc1garbage", "antigen")
    with pytest.raises(MessageError, match="exceeds"):
        schemas.parse(b"\0" * 100, "antigen", max_bytes=10)


def test_batches_have_a_row_limit():
    batch = np.zeros((schemas.MAX_BATCH + 1, 5, 2))
    with pytest.raises(MessageError, match="exceed the limit"):
        schemas.validate(
            dict(
                schema="antibodies",
                v=1,
                antigen_id="a",
                class_id="c",
                antigen=np.zeros((5, 2)),
                antibodies=batch,
                t_antigen=0.0,
                seed=0,
            ),
            "antibodies",
        )


def test_make_refuses_to_build_a_bad_message():
    with pytest.raises(MessageError, match="hand_cmd.angles_deg"):
        schemas.make("hand_cmd", seq=1, angles_deg=np.array([0, 0, 0, 0, np.nan]))


@pytest.mark.parametrize("name", sorted(schemas.SCHEMAS))
def test_every_schema_requires_its_fields(name):
    required = [f for f, spec in schemas.SCHEMAS[name].items() if spec.required]
    with pytest.raises(MessageError, match="missing"):
        schemas.validate({"schema": name, "v": 1}, name) if required else (_ for _ in ()).throw(
            MessageError("missing")
        )


@settings(max_examples=200, deadline=None)
@given(
    hnp.arrays(
        np.float64,
        st.tuples(st.integers(0, 6), st.just(5), st.just(2)),
        elements=st.one_of(
            st.floats(-5, 100),
            st.sampled_from([np.nan, np.inf, -np.inf, 20.0, 20.000001, 90.0, -1e-9]),
        ),
    )
)
def test_batch_range_check_is_the_element_wise_one(batch):
    """The fast per-column min/max check accepts exactly what an element-wise check accepts."""
    lo, hi = ranges.LOWER, ranges.UPPER
    expected = bool(np.all(np.isfinite(batch)) and np.all(batch >= lo) and np.all(batch <= hi))
    msg = dict(schema="antibodies", v=1, antigen_id="a", class_id="c", antigen=lo + 1.0,
               antibodies=batch, t_antigen=0.0, seed=0)
    try:
        schemas.validate(msg, "antibodies")
        accepted = True
    except MessageError as exc:
        accepted = False
        assert "antibodies" in str(exc)
    assert accepted == expected


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_small_unbounded_arrays_still_refuse_non_finite_values(bad):
    flex = np.full(5, 40.0)
    flex[3] = bad
    msg = dict(schema="hand_state", v=1, hand="h", seq=1, cmd_seq=1, t=0.0, flex_deg=flex,
               fsr_n=np.zeros(5), palm_force_n=0.0, stalled=np.zeros(5, bool))
    with pytest.raises(MessageError, match="flex_deg: contains NaN or infinite"):
        schemas.validate(msg, "hand_state")
    msg["flex_deg"] = np.full(5, 1e300)  # huge but finite, and this field has no bounds
    assert schemas.validate(msg, "hand_state")["flex_deg"][0] == 1e300


_VALUES = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-(2**40), 2**40),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=600),
    st.dictionaries(st.text(max_size=3), st.integers(), max_size=2),
    st.lists(st.integers(), max_size=3),
    hnp.arrays(
        st.sampled_from([np.float64, np.float32]),
        st.sampled_from([(5,), (5, 2), (4,), (2, 5, 2), ()]),
        elements=st.sampled_from([0.0, 1.0, 5.0, 40.0, -1.0, 2.0**126, np.nan, np.inf, 200.0]),
    ),
    hnp.arrays(
        st.sampled_from([np.int64, np.bool_]),
        st.sampled_from([(5,), (5, 2), (4,)]),
        elements=st.sampled_from([0, 1]),
    ),
)
_FIELDS = [(n, f, q) for name in schemas.SCHEMAS for n, f, q in schemas._plan(name) if q]


@settings(max_examples=300)
@given(st.sampled_from(_FIELDS), _VALUES)
def test_the_quick_check_passes_only_what_the_full_check_passes_unchanged(field, value):
    name, spec, quick = field
    if not quick(value):
        return
    out = schemas._check_field("s", name, spec, value)  # raises MessageError if it is wrong
    assert type(out) is type(value)
    if isinstance(value, np.ndarray):
        assert out.dtype == value.dtype and np.array_equal(out, value)
    else:
        assert out == value


@pytest.mark.parametrize("version", [True, 1.0, "1", None])
def test_the_version_must_be_the_integer(version):
    msg = schemas.make("error", service="x", reason="r", t=0.0)
    msg["v"] = version
    with pytest.raises(MessageError, match=r"error\.v: version"):
        schemas.validate(msg, "error")


def test_an_error_report_about_a_long_key_still_passes_its_own_schema():
    key = "coda/memory/" + "k" * 2000
    report = schemas.error_report("memory", "x" * 5000, key)
    assert schemas.validate(report, "error")["key"].startswith("coda/memory/kkk")
    assert len(report["key"]) <= schemas.MAX_TEXT and "chars)" in report["key"]
    assert len(report["reason"]) == 2000


@pytest.mark.parametrize("text", ["a", "a b", "a\nb", "x" * 128, "x" * 129, "", "ü-1", "a\u00a0b"])
def test_the_fast_id_check_passes_only_what_the_full_one_does(text):
    quick = schemas._quick(schemas.ID)(text)
    try:
        schemas._check_field("t", "id", schemas.ID, text)
        full = True
    except MessageError:
        full = False
    assert quick == full


def test_a_label_may_be_any_name_of_one_line():
    for name in ("فاطمه\u200cزهرا", "Zoë", "a\u00adb", "👩\u200d🔬"):  # ZWNJ, soft hyphen, ZWJ
        schemas.validate(antigen(person=name, source=name), "antigen")
    for bad in ("a\u2028b", "a\x85b", "a\tb"):
        with pytest.raises(MessageError, match="control character"):
            schemas.validate(antigen(person=bad), "antigen")


def test_an_error_reply_gives_its_reason_and_what_it_refused_whatever_sent_it():
    msg = schemas.error_report("hand-bridge", "hand on /dev/x sent no reading")
    assert schemas.error_of(codec.encode(msg)) == ("hand on /dev/x sent no reading", None)
    msg = schemas.error_report("hand", "object spec 'cube:0.15': too wide", "t/k", "object")
    assert schemas.error_of(codec.encode(msg)) == ("object spec 'cube:0.15': too wide", "object")
    # a queryable that took longer than the get's timeout: Zenoh answers b"Timeout"
    assert schemas.error_of(b"Timeout") == ("Timeout", None)
    assert schemas.error_of(b"") == ("no reason given", None)
