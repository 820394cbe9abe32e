"""The records nested in messages: a trial result, the outcome's best pair, a policy. Each is
checked wherever it travels, an error names its path, a trial gains the object-physics fields
with their defaults, and fields a record does not list travel on."""

from __future__ import annotations

import numpy as np
import pytest

from shared import codec, schemas

TRIAL = {
    "success": True, "damage": False, "flex_deg": [30.0] * 5, "fsr_n": [1.0] * 5,
    "peak_force_n": [2.0] * 5, "lift_m": 0.05, "slip_m": 0.001, "palm_force_n": 0.0,
    "seed": 3, "object": "cube:0.05", "in_hand": True, "stalled": [False] * 5,
    "posture": [[60.0, None]] * 5, "jitter": [0.001, 0.0, 2.0],
}


def _repertoire(trials: list) -> dict:
    n = len(trials)
    return schemas.make(
        "repertoire", antigen_id="a", class_id="c", antigen=np.full((5, 2), 1.0),
        t_antigen=1.0, object="cube:0.05", antibodies=np.full((n, 5, 2), 1.0),
        affinity=np.zeros(n), expected_reward=np.zeros(n), trial_success=np.ones(n, bool),
        trial_damage=np.zeros(n, bool), trials=trials, best_index=0, success_rate=1.0,
        generations=1, trials_used=n,
    )


def _round_trip(message: dict, name: str) -> dict:
    return schemas.parse(codec.encode(message), name)


def test_a_trial_without_the_new_fields_reads_with_their_defaults():
    got = _round_trip(_repertoire([TRIAL]), "repertoire")["trials"][0]
    assert got["held"] is False and got["broken"] is False
    assert got["object_force_n"] == [0.0] * 5
    assert got["flex_deg"] == TRIAL["flex_deg"] and got["posture"] == TRIAL["posture"]


def test_a_trial_with_the_new_fields_keeps_them_and_extra_fields_travel_on():
    trial = TRIAL | {"held": True, "broken": True, "object_force_n": [1, 2, 3, 4, 5.5],
                     "confirm_readings": [{"flex_deg": [1.0] * 5, "fsr_n": [0.0] * 5}],
                     "a_field_of_tomorrow": 7}
    got = _round_trip(_repertoire([trial]), "repertoire")["trials"][0]
    assert got["held"] is True and got["broken"] is True
    assert got["object_force_n"] == [1, 2, 3, 4, 5.5]
    assert got["a_field_of_tomorrow"] == 7 and got["confirm_readings"] == trial[
        "confirm_readings"]


@pytest.mark.parametrize("change, says", [
    ({"held": "yes"}, "repertoire.trials[1].held: expected true/false"),
    ({"broken": 1}, "repertoire.trials[1].broken: expected true/false"),
    ({"object_force_n": [1.0] * 4}, "repertoire.trials[1].object_force_n: expected 5 numbers"),
    ({"object_force_n": [1.0, 1.0, float("nan"), 1.0, 1.0]}, "object_force_n: expected finite"),
    ({"object_force_n": [1.0, -2.0, 1.0, 1.0, 1.0]}, "object_force_n: -2.0 is below"),
    ({"success": "true"}, "repertoire.trials[1].success"),
    ({"flex_deg": "thirty"}, "repertoire.trials[1].flex_deg: expected a list of numbers"),
])
def test_a_bad_trial_field_is_named_with_its_path(change, says):
    message = _repertoire([TRIAL, TRIAL]) | {"trials": [TRIAL, TRIAL | change]}  # as sent
    with pytest.raises(schemas.MessageError, match=says.replace("[", r"\[").replace("]", r"\]")):
        _round_trip(message, "repertoire")
    with pytest.raises(schemas.MessageError):  # nor does a bad one ever leave
        _repertoire([TRIAL | change])


def test_a_trial_that_is_not_a_map_is_named():
    with pytest.raises(schemas.MessageError, match=r"repertoire.trials\[0\]: expected a map"):
        _repertoire(["not a trial"])


def test_trial_replies_and_outcomes_check_their_trials():
    reply = schemas.make("trial_reply", hand="h", results=[TRIAL])
    assert _round_trip(reply, "trial_reply")["results"][0]["broken"] is False
    # a field sent as nil reads as missing (its default); a wrong type is named
    assert schemas.validate_record(TRIAL | {"held": None}, "trial")["held"] is False
    with pytest.raises(schemas.MessageError, match=r"trial_reply.results\[0\].damage"):
        schemas.make("trial_reply", hand="h", results=[TRIAL | {"damage": 2}])


def _outcome(**fields) -> dict:
    base = dict(antigen_id="a", class_id="c", response="primary", success=True, latency_s=1.0,
                best={"angles_deg": [40.0] * 5, "forces_n": [1.0] * 5, "reward": 0.5,
                      "affinity": 0.1, "index": 2},
                repertoire_size=3, repertoire_success_rate=1.0, trial=TRIAL, t_antigen=1.0)
    return schemas.make("outcome", **(base | fields))


def test_the_best_pair_is_typed_and_may_be_empty():
    got = _round_trip(_outcome(), "outcome")
    assert got["best"]["index"] == 2 and got["trial"]["held"] is False
    empty = _round_trip(_outcome(best={}, trial={"error": "no hand"}, success=False), "outcome")
    assert empty["best"] == {} and empty["trial"]["error"] == "no hand"
    for change, says in [({"angles_deg": [100.0] * 5}, "outcome.best.angles_deg: 100.0 is above"),
                         ({"index": -1}, "outcome.best.index"),
                         ({"reward": "high"}, "outcome.best.reward")]:
        with pytest.raises(schemas.MessageError, match=says):
            _outcome(best=_outcome()["best"] | change)


@pytest.fixture(scope="module")
def policy_message():
    from dataclasses import replace

    from services.trainer.config import GraspConfig
    from services.trainer.handmodel import HandModel
    from services.trainer.training import train_grasp_policy

    cfg = GraspConfig(td=replace(GraspConfig().td, episodes=50))
    model = HandModel([25, 28, 28, 28, 26], [0.17, 0.045, 0.04, 0.045, 0.05], 0.3)
    goal = np.array([[60, 4.0], [55, 1.2], [55, 1.2], [55, 1.2], [55, 1.0]])
    return train_grasp_policy(goal, model, cfg, seed=0)[0].to_message()


def test_a_policy_is_typed_where_it_travels(policy_message):
    from services.trainer.policy import GraspPolicy

    got = _round_trip(_outcome(policy=policy_message), "outcome")["policy"]
    assert got["q"].dtype == np.float32  # the table is not widened on the way
    back = GraspPolicy.from_message(got)
    np.testing.assert_array_equal(back.q, policy_message["q"])
    bad = policy_message | {"contact": np.zeros(5)}  # floats where flags belong
    with pytest.raises(schemas.MessageError, match="outcome.policy.contact: dtype"):
        _outcome(policy=bad)
    with pytest.raises(schemas.MessageError, match="outcome.policy.goal: shape"):
        _outcome(policy=policy_message | {"goal": np.zeros((4, 2))})
    nan_q = policy_message["q"].copy()
    nan_q[0, 0, 0] = np.nan
    with pytest.raises(schemas.MessageError, match="outcome.policy.q"):
        _outcome(policy=policy_message | {"q": nan_q})
    with pytest.raises(schemas.MessageError, match="outcome.policy.schema"):
        _outcome(policy=policy_message | {"schema": "other"})


def test_records_can_be_checked_alone():
    assert schemas.validate_record(TRIAL, "trial")["object_force_n"] == [0.0] * 5
    with pytest.raises(schemas.MessageError, match="trial.held"):
        schemas.validate_record(TRIAL | {"held": "no"}, "trial")
    assert set(schemas.RECORDS) == {"trial", "best", "policy"}
