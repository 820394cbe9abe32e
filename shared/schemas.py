"""Message schemas, all in one place: every payload is a map with `schema` and `v`.

`make(name, **fields)` builds a message and checks it before it leaves; `parse(payload, name)`
decodes and validates one on arrival and raises MessageError naming the field at fault.

Maps nested inside messages have schemas of their own too (RECORDS: a grasp `trial` result,
the outcome's `best` pair, a trainer `policy`), validated wherever they travel (`F(..., of=)`);
an error names the path (`repertoire.trials[3].held: expected true/false, got str`). A message
drops fields its schema does not list; a record keeps them (they were open maps, and a field a
new hand adds travels before its schema lists it), and fills in the defaults of optional
fields it lacks.
"""

from __future__ import annotations

import math
import time
import unicodedata
from dataclasses import dataclass
from typing import Any
from collections.abc import Callable

import numpy as np

from shared import codec, ranges

MAX_BATCH = 200_000
MAX_TEXT = 512
MAX_LIST = 10_000
# The grasp trial's placement jitter (DESIGN.md section 4): the default every stage places the
# object with (evaluator, trainer, benchmarks), and the most a trial request may ask for.
PLACEMENT_JITTER_M = 0.005
MAX_JITTER_M = 0.05
# Trials one request may ask of a hand: the evaluator asks tens; at about 0.25 s each this
# is minutes of one hand, not the hours a batch of MAX_BATCH postures would hold it for.
MAX_TRIALS_PER_REQUEST = 2048


class MessageError(ValueError):
    """A message rejected on arrival; str() is the reason published on the errors key.
    `refused` names what in it was refused when a caller must tell it apart: `"object"`, an
    object spec no hand can place, which asking again or asking another hand cannot mend."""

    OBJECT = "object"

    def __init__(self, reason: str, refused: str | None = None) -> None:
        super().__init__(reason)
        self.refused = refused


@dataclass(frozen=True)
class F:
    """One field: kind is str|int|float|bool|array|map|list|any."""

    kind: str
    required: bool = True
    shape: tuple | None = None  # arrays: dims, None = any length
    dtype: str = "f"  # arrays: allowed dtype kinds
    lo: Any = None
    hi: Any = None
    choices: tuple | None = None
    check: Callable[[Any], None] | None = None
    of: str | None = None  # map: a record of RECORDS; list: each item one
    default: Any = None  # records: the value a missing optional field reads as
    cast: bool = True  # float arrays: to float64 (False keeps a float32 Q-table float32)


_POSTURE_LO = ranges.LOWER
_POSTURE_HI = ranges.UPPER


def _object_spec(text: str) -> None:
    from shared.objects import ObjectSpecError, parse_object_spec

    try:
        parse_object_spec(text)
    except ObjectSpecError as exc:
        raise MessageError(str(exc)) from None


POSTURE = F("array", shape=(5, 2), lo=_POSTURE_LO, hi=_POSTURE_HI)
POSTURES = F("array", shape=(None, 5, 2), lo=_POSTURE_LO, hi=_POSTURE_HI)
ANGLES5 = F("array", shape=(5,), lo=ranges.ANGLE_MIN_DEG, hi=ranges.ANGLE_MAX_DEG)
FORCES5 = F("array", shape=(5,), lo=0.0, hi=1000.0)
MAX_ID = 128


def _id(text: str) -> None:
    """An id is one key chunk and goes into logs as it is: printable, no spaces, short (a
    newline in one would forge log lines)."""
    if len(text) > MAX_ID:
        raise MessageError(f"an id of {len(text)} characters (at most {MAX_ID})")
    if not text.isprintable() or any(c.isspace() for c in text):
        raise MessageError(f"id {text[:40]!r} has a space or a control character")


ID = F("str", check=_id)
check_id = _id  # for a command line's --id: the rule every id field is held to


def _one_line(text: str) -> None:
    """Who and where a demonstration came from is stored and shown as it is: one line."""
    if len(text) > MAX_TEXT:
        raise MessageError(f"longer than {MAX_TEXT} characters")
    if any(unicodedata.category(c) in ("Cc", "Zl", "Zp") for c in text):  # not Cf: ZWNJ
        raise MessageError(f"{text[:40]!r} has a control character (a newline, a tab...)")


LABEL = F("str", required=False, check=_one_line)  # person, source, the recording's glove
OBJECT = F("str", required=False, check=_object_spec)

# Records: maps nested in messages (a trial result, a best pair, a policy).
RECORDS: dict[str, dict[str, F]] = {
    # one grasp trial (DESIGN section 4; services/hand/sim.py TrialResult.to_dict), as the
    # hands reply it, the evaluator keeps it in a repertoire and the trainer reports its grasp
    "trial": {
        "success": F("bool", required=False, default=False),
        "damage": F("bool", required=False, default=False),
        "held": F("bool", required=False, default=False),
        "broken": F("bool", required=False, default=False),
        "object_force_n": F("floats", required=False, shape=(5,), lo=0.0, default=(0.0,) * 5),
        # shared.ranges.FAILURES, "" when it succeeded; absent where the hand does not say
        "failure": F("str", required=False),
        "flex_deg": F("floats", required=False, shape=(5,)),
        "fsr_n": F("floats", required=False, shape=(5,)),
        "peak_force_n": F("floats", required=False, shape=(5,), lo=0.0),
        "lift_m": F("float", required=False),
        "slip_m": F("float", required=False),
        "palm_force_n": F("float", required=False),
        "seed": F("int", required=False, lo=0),
        "object": F("str", required=False),
        "in_hand": F("bool", required=False),
        "stalled": F("list", required=False),
        "posture": F("list", required=False),
        "jitter": F("floats", required=False, shape=(3,)),
        "hand": F("str", required=False),
        "error": F("str", required=False),
        "sensed_reward": F("float", required=False),
        "confirm_readings": F("list", required=False),
        "confirm_trials": F("int", required=False, lo=0),
        "confirm_passed": F("int", required=False, lo=0),
    },
    # the outcome's best antibody-reward pair; empty when no grasp ran
    "best": {
        "angles_deg": F("floats", required=False, shape=(5,), lo=ranges.ANGLE_MIN_DEG,
                        hi=ranges.ANGLE_MAX_DEG),
        "forces_n": F("floats", required=False, shape=(5,), lo=ranges.FORCE_MIN_N,
                      hi=ranges.FORCE_MAX_N),
        "reward": F("float", required=False),
        "affinity": F("float", required=False, lo=0.0),
        "index": F("int", required=False, lo=0),
        # a secondary response's: the Eq. 4 distance of this demonstration to the class it
        # recalled (`affinity` is always the best antibody's distance to the demonstration)
        "recall_distance": F("float", required=False, lo=0.0),
    },
    # a trainer policy (services/trainer/policy.py GraspPolicy.to_message; docs/sarsa.md
    # *Messages*): each field typed and shaped per finger where present; that all are present
    # and agree with `config` is GraspPolicy.from_message's check (memory stores any table)
    "policy": {
        "schema": F("str", required=False, choices=("coda.grasp_policy",)),
        "v": F("int", required=False, lo=1),
        "algorithm": F("str", required=False),
        "q": F("array", cast=False),
        "goal": F("array", required=False, shape=(5, 2)),
        "target": F("array", required=False, shape=(5, 2)),
        "preshape": F("array", required=False, shape=(5, 2)),
        "grip_q": F("array", required=False, shape=(None, 5)),
        "grip_antibody": F("array", required=False, shape=(5, 2)),
        "contact": F("array", required=False, shape=(5,), dtype="b"),
        "flex_edges": F("array", required=False, shape=(5, None)),
        "force_edges": F("array", required=False, shape=(5, None)),
        "deltas": F("array", required=False, shape=(5, None)),
        "shield_k": F("array", required=False, shape=(5,)),
        "safe_n": F("array", required=False, shape=(5,)),
        "contact_deg": F("array", required=False, shape=(5,)),
        "flex_per_n": F("array", required=False, shape=(5,)),
        "shield": F("bool", required=False),
        "action_names": F("list", required=False),
        "config": F("map", required=False),
        "model": F("map", required=False),
    },
}
TRIAL = F("map", of="trial")
TRIALS = F("list", of="trial")
POLICY = F("map", required=False, of="policy")

SCHEMAS: dict[str, dict[str, F]] = {
    "antigen": {
        "antigen_id": ID,
        "glove": ID,
        "seq": F("int", lo=0),
        "posture": POSTURE,
        "t": F("float"),
        "object": OBJECT,
        "person": LABEL,
        "source": LABEL,
        # the glove a recording names (`# glove: ID`); `glove` is the source that published it
        "recorded_with": LABEL,
        "window": F("map", required=False),
    },
    "demo_request": {
        "posture": POSTURE,
        "object": OBJECT,
        "person": LABEL,
        "source": LABEL,
        "recorded_with": LABEL,
        "window": F("map", required=False),
    },
    "recall": {
        "antigen_id": ID,
        "hit": F("bool"),
        "class_id": ID,
        # Eq. 4 distance to the nearest class; absent when there was none to compare with
        "affinity": F("float", required=False, lo=0.0),
        "antigen": POSTURE,
        "t_antigen": F("float"),
        "object": OBJECT,
        "best": F("array", required=False, shape=(5, 2)),
        "best_reward": F("float", required=False),
        "policy": POLICY,
        "summary": F("map", required=False),
        "object_kind": F("str", required=False),
        "mature": F("map", required=False),
        # a miss into a class that matched but cannot answer: its status (interrupted, failing,
        # failed, pending) and why; the primary response runs again under its id
        "resumes": F("str", required=False),
        "seeds": F("array", required=False, shape=(None, 5, 2), lo=_POSTURE_LO, hi=_POSTURE_HI),
    },
    "antibodies": {
        "antigen_id": ID,
        "class_id": ID,
        "antigen": POSTURE,
        "antibodies": POSTURES,
        "t_antigen": F("float"),
        "object": OBJECT,
        "seed": F("int", lo=0),
        "mature": F("map", required=False),
    },
    "repertoire": {
        "antigen_id": ID,
        "class_id": ID,
        "antigen": POSTURE,
        "t_antigen": F("float"),
        "object": OBJECT,
        "antibodies": F("array", shape=(None, 5, 2)),
        "affinity": F("array", shape=(None,)),
        "expected_reward": F("array", shape=(None,)),
        "trial_success": F("array", shape=(None,), dtype="b"),
        "trial_damage": F("array", shape=(None,), dtype="b"),
        "trials": TRIALS,
        "best_index": F("int", lo=-1),
        "success_rate": F("float", lo=0, hi=1),
        "generations": F("int", lo=0),
        "trials_used": F("int", lo=0),
        "stats": F("map", required=False),
    },
    "outcome": {
        "antigen_id": ID,
        "class_id": ID,
        "response": F("str", choices=("primary", "secondary", "matured")),
        "success": F("bool"),
        "latency_s": F("float", lo=0.0),
        "best": F("map", of="best"),
        "repertoire_size": F("int", lo=0),
        "repertoire_success_rate": F("float", lo=0, hi=1),
        "trial": TRIAL,
        "object": OBJECT,
        "t_antigen": F("float"),
        "repertoire": F("map", required=False),
        "policy": POLICY,
        "execution": F("map", required=False),
        "stages": F("map", required=False),
        "maturation": F("map", required=False),
    },
    "hand_cmd": {
        "seq": F("int", lo=0),
        "angles_deg": ANGLES5,
        "force_limit_n": F("array", required=False, shape=(5,), lo=0.0, hi=ranges.FORCE_MAX_N),
        "wrist_deg": F("float", required=False, lo=-90.0, hi=90.0),
        "settle_s": F("float", required=False, lo=0.0, hi=2.0),
        "sender": F("str", required=False),
    },
    "hand_state": {
        "hand": ID,
        "seq": F("int", lo=0),
        "cmd_seq": F("int", lo=-1),
        "t": F("float"),
        "flex_deg": F("array", shape=(5,)),
        "fsr_n": F("array", shape=(5,)),
        "palm_force_n": F("float"),
        "stalled": F("array", shape=(5,), dtype="b"),
        "object": F("str", required=False),
    },
    "trial_request": {
        "object": F("str", check=_object_spec),
        "postures": POSTURES,
        "seeds": F("array", shape=(None,), dtype="iu"),
        "jitter_m": F("float", lo=0.0, hi=MAX_JITTER_M),
    },
    "trial_reply": {"hand": ID, "results": TRIALS},
    "scene": {
        "action": F("str", choices=("place", "lift", "open")),
        "object": OBJECT,
        "seed": F("int", required=False, lo=0),
        "jitter_m": F("float", required=False, lo=0, hi=MAX_JITTER_M),
    },
    "scene_reply": {"hand": ID, "action": F("str"), "result": F("map")},
    "demo_reply": {"antigen_id": ID, "glove": ID, "seq": F("int", lo=0), "t": F("float")},
    "stored": {
        "antigen_id": ID,
        "class_id": ID,
        "stored": F("bool"),
        "reason": F("str", required=False),
        "path": F("str", required=False),
        "t": F("float"),
        "response": F("str", required=False),
        "changed": F("list", required=False),
        "maturing": F("str", required=False),
    },
    "error": {
        "service": ID,
        "reason": F("str"),
        "key": F("str", required=False),
        "refused": F("str", required=False),
        "t": F("float"),
    },
}
VERSIONS = {name: 1 for name in SCHEMAS}


def _fail(schema: str, field: str, why: str) -> None:
    raise MessageError(f"{schema}.{field}: {why}")


def _check_str(schema: str, name: str, spec: F, value: Any) -> Any:
    if not isinstance(value, str):
        _fail(schema, name, f"expected text, got {type(value).__name__}")
    if not value and spec.required:
        _fail(schema, name, "must not be empty")
    if len(value) > MAX_TEXT and spec.check is None and name != "reason":
        _fail(schema, name, f"longer than {MAX_TEXT} characters")
    if spec.choices and value not in spec.choices:
        _fail(schema, name, f"{value!r} is not one of {', '.join(spec.choices)}")
    return value


def _check_bool(schema: str, name: str, spec: F, value: Any) -> Any:
    if not isinstance(value, bool):
        _fail(schema, name, f"expected true/false, got {type(value).__name__}")
    return value


def _check_number(schema: str, name: str, spec: F, value: Any) -> Any:
    kind = spec.kind
    ok = isinstance(value, int) and not isinstance(value, bool)
    if kind == "float":
        ok = ok or isinstance(value, float)
    if not ok:
        _fail(
            schema,
            name,
            f"expected {'an integer' if kind == 'int' else 'a number'}, got {type(value).__name__}",
        )
    if kind == "float":
        value = float(value)
        if not math.isfinite(value):
            _fail(schema, name, f"must be finite, got {value}")
    if spec.lo is not None and value < spec.lo:
        _fail(schema, name, f"{value} is below {spec.lo}")
    if spec.hi is not None and value > spec.hi:
        _fail(schema, name, f"{value} is above {spec.hi}")
    return value


def _check_map(schema: str, name: str, spec: F, value: Any) -> Any:
    if not isinstance(value, dict):
        _fail(schema, name, f"expected a map, got {type(value).__name__}")
    if spec.of is not None:
        return _record(value, spec.of, f"{schema}.{name}")
    return value


def _check_list(schema: str, name: str, spec: F, value: Any) -> Any:
    if not isinstance(value, list):
        _fail(schema, name, f"expected a list, got {type(value).__name__}")
    if len(value) > MAX_LIST:
        _fail(schema, name, f"more than {MAX_LIST} items")
    if spec.of is not None:
        out = []
        for i, item in enumerate(value):
            if not isinstance(item, dict):
                _fail(schema, f"{name}[{i}]", f"expected a map, got {type(item).__name__}")
            out.append(_record(item, spec.of, f"{schema}.{name}[{i}]"))
        return out
    return value


def _check_floats(schema: str, name: str, spec: F, value: Any) -> Any:
    """A list of finite numbers (JSON-able readings such as a trial's flex_deg), of the
    spec's length, within [lo, hi]; numpy arrays pass as they are."""
    items = value.tolist() if isinstance(value, np.ndarray) else value
    if not isinstance(items, (list, tuple)):
        _fail(schema, name, f"expected a list of numbers, got {type(value).__name__}")
    if spec.shape is not None and len(items) != spec.shape[0]:
        _fail(schema, name, f"expected {spec.shape[0]} numbers, got {len(items)}")
    for v in items:
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            _fail(schema, name, f"expected finite numbers, got {v!r}")
        if spec.lo is not None and v < spec.lo:
            _fail(schema, name, f"{v} is below {spec.lo}")
        if spec.hi is not None and v > spec.hi:
            _fail(schema, name, f"{v} is above {spec.hi}")
    return value


def _record(value: dict, record: str, where: str) -> dict:
    """A nested map checked against RECORDS[record]: a new map with the declared fields
    checked, the defaults of missing optional ones filled in, other fields kept as they are."""
    out = dict(value)
    for field, spec in RECORDS[record].items():
        v = value.get(field)
        if v is None:
            if spec.required:
                raise MessageError(f"{where}.{field}: missing")
            if spec.default is not None:
                d = spec.default
                out[field] = list(d) if isinstance(d, tuple) else d
            continue
        out[field] = _check_field(where, field, spec, v)
    return out


def validate_record(value: Any, record: str, where: str | None = None) -> dict:
    """Check one nested map (a trial result, a best pair, a policy) against RECORDS[record];
    MessageError names the field (`where.field`, `where` defaulting to the record's name)."""
    if not isinstance(value, dict):
        raise MessageError(f"{where or record}: expected a map, got {type(value).__name__}")
    return _record(value, record, where or record)


def _check_any(schema: str, name: str, spec: F, value: Any) -> Any:
    return value


_F64 = np.dtype(np.float64)


def _check_array(schema: str, name: str, spec: F, value: Any) -> np.ndarray:
    if not isinstance(value, np.ndarray):
        _fail(
            schema,
            name,
            f"expected an array (bytes with dtype and shape), got {type(value).__name__}",
        )
    kind = value.dtype.kind
    if kind not in spec.dtype:
        _fail(schema, name, f"dtype {value.dtype} not allowed here")
    if spec.shape is not None and value.shape != spec.shape:  # equal: a fixed shape, fine
        if value.ndim != len(spec.shape) or any(
            want is not None and got != want for want, got in zip(spec.shape, value.shape)
        ):
            want = "x".join("N" if d is None else str(d) for d in spec.shape)
            _fail(schema, name, f"shape {tuple(value.shape)} is not {want}")
        if value.ndim and value.shape[0] > MAX_BATCH:
            _fail(schema, name, f"{value.shape[0]} rows exceed the limit of {MAX_BATCH}")
    if kind == "f":
        if value.dtype is not _F64 and spec.cast:
            value = value.astype(np.float64)
        if value.size:
            _check_range(schema, name, spec, value)
    return value


_CHECKS: dict[str, Callable[[str, str, F, Any], Any]] = {
    "str": _check_str,
    "bool": _check_bool,
    "int": _check_number,
    "float": _check_number,
    "map": _check_map,
    "list": _check_list,
    "floats": _check_floats,
    "array": _check_array,
    "any": _check_any,
}


def _check_field(schema: str, name: str, spec: F, value: Any) -> Any:
    value = _CHECKS[spec.kind](schema, name, spec, value)
    if spec.check is not None:
        try:
            spec.check(value)
        except MessageError as exc:
            _fail(schema, name, str(exc))
    return value


def _check_range(schema: str, name: str, spec: F, value: np.ndarray) -> None:
    """Finite and within [lo, hi]: the array's min and max against the tightest bounds decide
    at once (every message on the bus passes here); only when they do not does an
    element-wise pass against per-element bounds say which way it fails."""
    lo_tight, hi_tight = _tight_bounds(spec)
    if value.size <= 16 and _small_within(value, lo_tight, hi_tight):
        return
    low, high = float(value.min()), float(value.max())  # NaN in any element makes both NaN
    if not (math.isfinite(low) and math.isfinite(high)):
        _fail(schema, name, "contains NaN or infinite values")
    if low >= lo_tight and high <= hi_tight:
        return
    if spec.lo is not None and np.any(value < spec.lo):
        _fail(schema, name, f"values below the allowed range (min {low:.4g})")
    if spec.hi is not None and np.any(value > spec.hi):
        _fail(schema, name, f"values above the allowed range (max {high:.4g})")


_TIGHT: dict[int, tuple[float, float]] = {}
_HUGE = float(np.finfo(np.float64).max)  # 'no bound', but still finite


def _small_within(value: np.ndarray, lo: float, hi: float) -> bool:
    """Every element finite and within [lo, hi], for a state or a posture: Python floats beat
    numpy reductions there. A finite sum means no NaN or infinity; a sum that overflows only
    sends the value to the slower check."""
    xs = value.ravel().tolist()
    return lo <= min(xs) and max(xs) <= hi and math.isfinite(sum(xs))


def _tight_bounds(spec: F) -> tuple[float, float]:
    """(largest lower bound, smallest upper bound) of a field, scalar or per element; finite
    (an unbounded side is the largest float), so a value inside them is finite too."""
    tight = _TIGHT.get(id(spec))
    if tight is None:
        lo = -_HUGE if spec.lo is None else float(np.max(spec.lo))
        hi = _HUGE if spec.hi is None else float(np.min(spec.hi))
        tight = _TIGHT[id(spec)] = (lo, hi)
    return tight


def _quick(spec: F) -> Callable[[Any], bool] | None:
    """A predicate true only for values the full check would pass unchanged, in a few
    operations (every message on the bus passes here); anything it does not pass, or a field
    it has none for, gets the full check, which names what is wrong."""
    if spec is ID:  # every message carries ids: the full check's verdict, in a few operations
        return lambda v: (
            type(v) is str and 0 < len(v) <= MAX_ID and v.isprintable() and " " not in v
        )
    if spec.check is not None or spec.of is not None or not spec.cast:
        return None
    kind = spec.kind
    lo = -_HUGE if spec.lo is None or kind == "array" else spec.lo
    hi = _HUGE if spec.hi is None or kind == "array" else spec.hi
    if kind == "str":
        shortest, choices = (1 if spec.required else 0), spec.choices
        if choices:
            return lambda v: type(v) is str and v in choices
        return lambda v: type(v) is str and shortest <= len(v) <= MAX_TEXT
    if kind == "bool":
        return lambda v: type(v) is bool
    if kind == "int":
        return lambda v: type(v) is int and lo <= v <= hi
    if kind == "float":  # NaN fails both comparisons; an infinity fails one
        return lambda v: type(v) is float and lo <= v <= hi
    if kind == "map":
        return lambda v: type(v) is dict
    if kind == "list":
        return lambda v: type(v) is list and len(v) <= MAX_LIST
    if kind != "array" or spec.shape is None or None in spec.shape:
        return None
    shape, size = spec.shape, math.prod(spec.shape)
    if spec.dtype == "b":
        return lambda v: type(v) is np.ndarray and v.dtype.kind == "b" and v.shape == shape
    if spec.dtype != "f" or size > 16:
        return None
    lo_t, hi_t = _tight_bounds(spec)

    def small_floats(v: Any) -> bool:
        return (
            type(v) is np.ndarray
            and v.dtype is _F64
            and v.shape == shape
            and _small_within(v, lo_t, hi_t)
        )

    return small_floats


_PLANS: dict[str, list[tuple[str, F, Callable[[Any], bool] | None]]] = {}


def _plan(schema: str) -> list[tuple[str, F, Callable[[Any], bool] | None]]:
    plan = _PLANS.get(schema)
    if plan is None:
        plan = _PLANS[schema] = [(n, f, _quick(f)) for n, f in SCHEMAS[schema].items()]
    return plan


def validate(message: Any, expected: str) -> dict:
    """Check a decoded message against its schema; return it with arrays normalised."""
    if not isinstance(message, dict):
        raise MessageError(f"{expected}: message must be a map")
    name = message.get("schema")
    if name != expected:
        raise MessageError(f"schema: expected {expected!r}, got {name!r}")
    version = message.get("v")
    if type(version) is not int or version != VERSIONS[expected]:  # not True, not 1.0
        raise MessageError(
            f"{expected}.v: version {version!r} is not supported "
            f"(this build speaks v{VERSIONS[expected]})"
        )
    out = {"schema": name, "v": message["v"]}
    for field, spec, quick in _plan(expected):
        value = message.get(field)
        if value is None:
            if spec.required:
                _fail(expected, field, "missing")
        elif quick is not None and quick(value):
            out[field] = value
        else:
            out[field] = _check_field(expected, field, spec, value)
    return out


def error_report(
    service: str, reason: str, key: str | None = None, refused: str | None = None
) -> dict:
    """An `error` message that always passes its own schema: a key longer than a field may
    be is cut (and says so) rather than make the report itself fail and vanish."""
    if key and len(key) > MAX_TEXT:
        key = key[: MAX_TEXT - 20] + f"...(+{len(key) - MAX_TEXT + 20} chars)"
    return make(
        "error",
        service=service,
        reason=reason[:2000],
        key=key or None,
        refused=refused,
        t=time.time(),
    )


def error_of(raw: bytes) -> tuple[str, str | None]:
    """An error reply's reason and what it refused (`MessageError.refused`): a service's
    `error` map, or Zenoh's own text (a query that timed out is answered `Timeout`)."""
    try:
        msg = codec.decode(raw)
    except codec.CodecError:
        return raw.decode("utf-8", "replace")[:200] or "no reason given", None
    if not isinstance(msg, dict):
        return repr(msg)[:200], None
    refused = msg.get("refused")
    return str(msg.get("reason")), refused if isinstance(refused, str) else None


def make(name: str, **fields: Any) -> dict:
    """A message of schema `name`, validated so that nothing malformed is ever sent."""
    message = {
        "schema": name,
        "v": VERSIONS[name],
        **{k: v for k, v in fields.items() if v is not None},
    }
    validate(message, name)
    return message


def parse(payload: bytes, expected: str, max_bytes: int = codec.MAX_MESSAGE_BYTES) -> dict:
    try:
        message = codec.decode(payload, max_bytes)
    except codec.CodecError as exc:
        raise MessageError(f"{expected}: {exc}") from None
    return validate(message, expected)
