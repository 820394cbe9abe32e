"""The object-physics world: break forces, the disturbance, the catalogue, the splits."""

from __future__ import annotations

import numpy as np
import pytest

from services.hand.model import HandParams
from services.hand.sim import HandSim
from shared.objects import (
    GRASP_TYPES,
    ObjectSpecError,
    catalogue,
    catalogue_entries,
    grasp_type,
    parse_object_spec,
)


def posture(angle: float, thumb_n: float, finger_n: float) -> np.ndarray:
    return np.column_stack([np.full(5, float(angle)), [thumb_n] + [finger_n] * 4])


def test_break_and_grasp_parse_and_print_back():
    spec = parse_object_spec("sphere:0.02,mass=0.05,break=4,grasp=tripod")
    assert spec.break_n == 4.0 and spec.grasp == "tripod" and spec.mass == 0.05
    assert parse_object_spec(str(spec)) == spec
    assert parse_object_spec("cube:0.05").break_n is None  # unbreakable unless said
    box = parse_object_spec("box:0.01x0.03x0.05")
    assert box.half_width == pytest.approx(0.005) and box.height == pytest.approx(0.05)


@pytest.mark.parametrize(
    "text, says",
    [
        ("cube:0.05,break=-1", "break must be a positive number"),
        ("cube:0.05,mass=1e-9", "mass 1e-09 kg is outside 0.002..10 kg"),
        ("cube:0.05,mass=1000", "mass 1000 kg is outside 0.002..10 kg"),
        ("cube:0.05,friction=100", "friction 100 is outside 0.05..2"),
        ("egg,break=1e-6", "break 1e-06 N is outside 0.1..1000 N"),
        ("egg,spec=cube:0.05", "unknown option 'spec=cube:0.05'"),
        ("cylinder:0.02,0.07", "unknown option '0.07'; use mass=KG, friction=MU, break=N or "
         "grasp=TYPE (sizes are joined by x, as in cylinder:0.025x0.06)"),
        ("cube:0.05,grasp=claw", "grasp 'claw' is not one of power, tripod, pinch, lateral"),
        ("cube:0.05,colour=red", "unknown option 'colour=red'"),
        ("cube:0.05,mass=0.1,mass=0.2", "mass is given twice"),
        ("egg,break=3,break=4", "break is given twice"),
        ("box:0.01x0.03", "box takes 3 size(s) in metres (XxYxZ)"),
        ("teapot", "or a catalogue object (apple, block, bottle"),
    ],
)
def test_bad_specs_are_named(text, says):
    with pytest.raises(ObjectSpecError, match="object spec") as err:
        parse_object_spec(text)
    assert says in str(err.value)


def test_catalogue_names_resolve_with_overrides():
    egg = parse_object_spec("egg")
    assert egg.name == "egg" and str(egg) == "egg" and egg.break_n is not None
    heavier = parse_object_spec("egg,mass=0.07")
    assert heavier.mass == 0.07 and heavier.break_n == egg.break_n
    assert parse_object_spec(" Egg ").name == "egg"


def test_the_catalogue_spans_what_the_issue_asks_for():
    entries = catalogue_entries()
    assert len(entries) >= 20
    specs = catalogue()
    fragile = [n for n, s in specs.items() if s.break_n is not None and s.break_n <= 8]
    heavy = [n for n, s in specs.items() if s.mass >= 0.15]
    slippery = [n for n, s in specs.items() if s.friction <= 0.45]
    small = [n for n, s in specs.items() if 2 * s.half_width <= 0.025]
    urdfs = [n for n, s in specs.items() if s.shape == "urdf"]
    assert len(fragile) >= 3 and len(heavy) >= 3 and len(slippery) >= 2
    assert len(small) >= 3 and len(urdfs) >= 5
    assert "mug" in urdfs
    for name, (spec, entry) in entries.items():
        assert entry["split"] in ("dev", "test"), name
        assert entry["source"].strip(), name
        assert grasp_type(spec) in GRASP_TYPES
    assert {grasp_type(s) for s in specs.values()} == set(GRASP_TYPES)


def test_grasp_type_follows_size_when_not_given():
    assert grasp_type(parse_object_spec("cylinder:0.006x0.1")) == "pinch"
    assert grasp_type(parse_object_spec("sphere:0.017")) == "tripod"
    assert grasp_type(parse_object_spec("cylinder:0.03x0.1")) == "power"
    assert grasp_type(parse_object_spec("box:0.08x0.1x0.02")) == "lateral"


def test_splits_are_disjoint_in_objects_and_people():
    from coda.bench_grasp import OBJECTS, PERSONS, split_cases, split_objects

    dev, test = set(split_objects("dev")), set(split_objects("test"))
    assert dev and test and not dev & test
    assert dev | test == set(catalogue())
    assert not set(PERSONS["dev"]) & set(PERSONS["test"])
    assert {p for _, p in split_cases("test", 2)} <= set(PERSONS["test"])
    assert split_objects("easy") == OBJECTS


def test_the_probe_split_is_drawn_once_and_spans_the_catalogue_s_kinds():
    from coda.bench_grasp import PERSONS, probe_objects, split_objects

    drawn = split_objects("probe")
    assert drawn == probe_objects() and len(drawn) == 16  # the same objects on every run
    assert probe_objects(seed=1) != drawn
    specs = [parse_object_spec(o) for o in drawn]
    assert {s.shape for s in specs} == {"sphere", "cylinder", "box", "cube"}
    assert {grasp_type(s) for s in specs} >= {"power", "tripod", "pinch"}
    assert all(0.01 <= s.mass <= 0.25 and 0.25 <= s.friction <= 1.0 for s in specs)
    fragile = [s.break_n for s in specs if s.break_n]
    assert fragile and all(5 <= b <= 30 for b in fragile) and len(fragile) < len(specs)
    assert not set(PERSONS["probe"]) & (set(PERSONS["test"]) | set(PERSONS["dev"]))
    assert not set(drawn) & set(split_objects("test"))


def test_the_fragile_split_breaks_where_a_tightened_grip_presses():
    from coda.bench_grasp import FRAGILE_BREAK_N, PERSONS, split_objects

    drawn = split_objects("fragile")
    assert drawn == split_objects("fragile") and len(drawn) == 16
    specs = [parse_object_spec(o) for o in drawn]
    assert {s.shape for s in specs} == {"sphere", "cylinder", "box", "cube"}
    lo, hi = FRAGILE_BREAK_N
    assert all(lo <= s.break_n <= hi for s in specs)  # every one breaks
    others = set(PERSONS["dev"]) | set(PERSONS["test"]) | set(PERSONS["probe"])
    assert not set(PERSONS["fragile"]) & others
    assert not set(drawn) & (set(split_objects("probe")) | set(split_objects("test")))


def test_the_delicate_split_breaks_below_a_four_finger_grip():
    from coda.bench_grasp import DELICATE_BREAK_N, DELICATE_MASS_KG, PERSONS, split_objects

    drawn = split_objects("delicate")
    assert drawn == split_objects("delicate") and len(drawn) == 16
    specs = [parse_object_spec(o) for o in drawn]
    lo, hi = DELICATE_BREAK_N
    assert all(lo <= s.break_n <= hi for s in specs)
    m_lo, m_hi = DELICATE_MASS_KG
    assert all(m_lo <= s.mass <= m_hi for s in specs)
    others = {p for split in ("dev", "test", "probe", "fragile") for p in PERSONS[split]}
    assert not set(PERSONS["delicate"]) & others
    seen = {o for split in ("probe", "fragile", "test") for o in split_objects(split)}
    assert not set(drawn) & seen


def test_the_heavy_split_is_heavier_than_the_catalogue_and_never_breaks():
    from coda.bench_grasp import HEAVY_FRICTION, HEAVY_MASS_KG, PERSONS, split_objects

    drawn = split_objects("heavy")
    assert drawn == split_objects("heavy") and len(drawn) == 16
    specs = [parse_object_spec(o) for o in drawn]
    m_lo, m_hi = HEAVY_MASS_KG
    f_lo, f_hi = HEAVY_FRICTION
    assert all(m_lo <= s.mass <= m_hi and f_lo <= s.friction <= f_hi for s in specs)
    assert max(s.mass for s in specs) > max(s.mass for s in catalogue().values())
    assert not any(s.break_n for s in specs)
    others = {p for split in PERSONS if split != "heavy" for p in PERSONS[split]}
    assert not set(PERSONS["heavy"]) & others
    seen = {o for split in ("probe", "fragile", "delicate", "test") for o in split_objects(split)}
    assert not set(drawn) & seen


def test_every_split_has_a_name_in_the_tables():
    from coda.bench_grasp import SPLIT_NAMES, SPLITS

    assert set(SPLITS) | {"demo"} == set(SPLIT_NAMES)


def test_a_fragile_object_under_a_hard_closure_is_broken(sim):
    crushed = sim.trial("strawberry", posture(90, 10, 10), seed=0)
    assert crushed.broken and not crushed.success
    assert crushed.held  # it came up: broken, not dropped
    assert np.max(crushed.object_force_n) > catalogue()["strawberry"].break_n
    gentle = sim.trial("strawberry", posture(60, 1, 0.5), seed=0)
    assert gentle.success and not gentle.broken
    assert np.max(gentle.object_force_n) < catalogue()["strawberry"].break_n
    data = crushed.to_dict()
    assert data["broken"] is True and len(data["object_force_n"]) == 5
    assert data["failure"] == "broken" and gentle.failure == ""


def test_the_same_closure_on_an_unbreakable_object_is_not_broken(sim):
    assert not sim.trial("cube:0.05", posture(90, 10, 10), seed=0).broken


def test_a_heavy_object_drops_at_light_limits_and_holds_at_firm_ones(sim):
    spec = "cylinder:0.03x0.1,mass=0.2,friction=0.6"
    for seed in (0, 1):
        assert not sim.trial(spec, posture(60, 0.5, 0.5), seed=seed).held
    for seed in (0, 1):
        firm = sim.trial(spec, posture(60, 4, 2), seed=seed)
        assert firm.success, firm.to_dict()


def test_the_disturbance_drops_a_grasp_that_only_rests_on_the_fingers(sim):
    """Fingers that stop at first touch cradle the ball: it comes up with a still lift, and
    the shakes throw it out."""
    cradle = posture(90, 0.1, 0.1)
    still = HandSim(HandParams(shake_cycles=0.0, vertical_shake_cycles=0.0, hold_s=0.1))
    assert still.trial("tennis-ball", cradle, seed=0).held
    shaken = sim.trial("tennis-ball", cradle, seed=0)
    assert not shaken.held and not shaken.success
    assert shaken.failure.startswith("dropped in the ") and "shake" in shaken.failure
    still.close()


def test_a_failed_trial_says_why(sim):
    """The first reason that applies: a user whose object scores 0 % learns whether the hand
    never reached it, could not raise it, or let it go."""
    assert sim.trial("cube:0.05", posture(10, 3, 3), seed=0).failure == "not touched"
    assert sim.trial("cube:0.01", posture(90, 3, 3), seed=0).failure == "not touched"
    heavy = sim.trial("cube:0.05,mass=0.4", posture(50, 0.5, 0.5), seed=0)
    assert heavy.failure == "not lifted" and heavy.lift_m < 0.01
    assert sim.trial("cube:0.05", posture(50, 4, 4), seed=0).failure == ""
    assert sim.trial("egg", posture(90, 20, 20), seed=0).failure in ("broken", "hand damage")


def test_placement_jitter_includes_yaw_up_to_fifteen_degrees(sim):
    yaws = [sim.place("cube:0.05", seed=s)[2] for s in range(40)]
    assert max(np.abs(yaws)) <= 15.0
    assert max(np.abs(yaws)) > 12.0  # the range is used, not only +-10


def test_a_urdf_object_is_recentred_under_the_palm_and_grasped(sim):
    # (its URDF puts the mass centre 12 mm off the shape's centre: some placements tip it out)
    result = sim.trial("urdf:duck_vhacd.urdf@0.6", posture(50, 3, 1), seed=1)
    assert np.count_nonzero(result.object_force_n > 0.2) >= 3  # touched from several sides
    assert result.success, result.to_dict()


# A posture (flex deg, thumb limit N, finger limits N) that held each catalogue object at the
# first fitting placement, found by the grid of `coda bench baselines` and, for the test
# split's objects, the same grid run by hand. An object no posture holds has no place here.
HOLDS = {
    "egg": (60, 5, 1), "paper-cup": (45, 1, 0.5), "strawberry": (45, 1, 0.5),
    "cherry-tomato": (60, 5, 3), "kiwi": (75, 5, 0.5), "bottle": (75, 5, 2),
    "can": (75, 5, 2), "mug": (90, 2, 2), "apple": (60, 5, 1), "glass": (60, 5, 3),
    "soap": (90, 5, 3), "glue-stick": (60, 3, 3), "marker": (90, 2, 1),
    "key-block": (45, 1, 0.5), "jenga": (60, 5, 1), "lego": (45, 1, 0.5),
    "duck": (45, 1, 0.5), "teddy": (90, 3, 1), "tennis-ball": (45, 1, 0.5),
    "block": (60, 1, 0.5), "sponge": (45, 1, 0.5), "chocolate-egg": (45, 5, 1),
    "bun": (45, 1, 0.5),
}


def test_every_catalogue_object_loads_and_some_posture_holds_it(sim):
    assert set(HOLDS) == set(catalogue())
    failed = {}
    for name, (angle, thumb, finger) in HOLDS.items():
        result = sim.trial(name, posture(angle, thumb, finger), seed=20_000)
        if not result.success:
            failed[name] = (result.held, result.broken, result.damage)
    assert not failed, failed


def test_an_object_wider_than_the_open_hand_is_refused_naming_it(sim):
    """Its fingers would start inside it, and the open hand would "damage" itself on it."""
    for spec in ("cube:0.15", "box:0.2x0.2x0.05", "cylinder:0.1x0.05"):
        with pytest.raises(ObjectSpecError, match="too wide for the open hand") as err:
            sim.trial(spec, posture(0, 1, 1), seed=0)
        assert repr(spec) in str(err.value) and "mm inside it" in str(err.value)
    with pytest.raises(ObjectSpecError, match="too wide"):  # refused again, at once
        sim.place("cube:0.15")
    assert sim.current is None  # the refusal left no object in the scene
    with pytest.raises(ValueError, match="no object is placed"):
        sim.lift_test()
    for seed in range(8):  # about the widest that fits: clear of it at every placement
        wide = sim.trial("cube:0.10", posture(0, 1, 1), seed=seed)
        assert not wide.damage and wide.failure == "not touched", (seed, wide.to_dict())
    assert sim.trial("cube:0.05", posture(50, 4, 4), seed=0).success  # the sim goes on


def test_an_object_wider_than_the_whole_open_hand_is_refused_though_the_hand_sits_above_it(sim):
    """A 30 cm teddy: the open hand stops above its top, so its fingers start clear of it and
    close on nothing ("not touched"); it is refused by its width instead."""
    with pytest.raises(ObjectSpecError, match="cm across where it is narrowest") as err:
        sim.place("mesh:teddy2_VHACD_CHs.obj@0.3")
    assert "more than the open hand's whole 23 cm span" in str(err.value)
    sim.place("mesh:teddy2_VHACD_CHs.obj@0.2")  # 22 cm across: no wider than the hand


def test_a_drop_is_named_alike_by_the_trial_and_by_a_lift_that_does_not_watch(sim):
    """The trial stops once the object lies out of reach; the trainer's lift runs every
    phase: both name the first phase that ended with nothing touching the object."""
    for spec, seed in (("cylinder:0.025x0.06", 1), ("egg", 1), ("tennis-ball", 0)):
        closure = posture(40, 1, 1) if spec != "tennis-ball" else posture(90, 0.1, 0.1)
        watched = sim.trial(spec, closure, seed=seed)
        sim.place(spec, seed=seed)
        sim.grasp(closure)
        unwatched = sim.lift_test()
        assert watched.failure.startswith("dropped in the "), (spec, watched.failure)
        assert unwatched["failure"] == watched.failure, spec
