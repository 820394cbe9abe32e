"""Rule `grip` on real processes and a real router: the trainer (the rule on by default; here
with 3 episodes, from its own flags) learns its grip table from episodes on the two live
simulated hands (a batch at once, one episode each) inside the primary response, sends it in
the outcome's policy (with the per-finger tables, which train while the hand grasps), and the
secondary response drives the hand with the stored table."""

from __future__ import annotations

import numpy as np
from test_memory_service_faults import FAST, _logs, glove  # noqa: F401 (glove: the fixture)

from services.trainer.grip import GRIP_ACTIONS


def _teach_cube(procs, glove, tmp_path, hands: int, *trainer_flags: str) -> tuple[str, dict]:  # noqa: F811
    """Memory, `hands` hands, cloner, evaluator and a trainer with `trainer_flags` after
    FAST's; teach the cube, return its antigen id and its primary outcome."""
    procs.service("memory", "memory", "--data-dir", str(tmp_path / "data"))
    for k in range(1, hands + 1):
        procs.service("hand", f"hand-{k}")
    for service in ("cloner", "evaluator"):
        procs.service(service, service, *FAST[service])
    procs.service("trainer", "trainer", *FAST["trainer"], *trainer_flags)
    glove.wait_alive({"memory": 1, "hand": hands, "cloner": 1, "evaluator": 1, "trainer": 1})
    first = glove.teach("cube")
    try:
        return first, glove.wait("outcome", first, 240)
    except AssertionError as exc:
        raise AssertionError(f"{exc}\n{_logs(procs)}") from None


def test_the_trainer_learns_its_grip_on_the_live_hand_and_memory_keeps_it(
    procs, glove, tmp_path  # noqa: F811 (the imported fixture)
) -> None:
    # a batch runs on both hands; rule grip.compare (off by default) spends some of the 3
    # episodes commanding the next passing antibodies, on the live hands too
    first, outcome = _teach_cube(procs, glove, tmp_path, 2, "--grasp.grip.compare", "3")
    assert glove.wait("stored", first, 20)["stored"] is True
    assert outcome["response"] == "primary"
    stages = outcome["stages"]
    assert stages["grip_episodes"] == 3  # the budget: compare episodes and the table's
    assert stages["compare_episodes"] >= 2, stages  # the cube has other passing antibodies
    assert stages["compare_episodes"] + len(stages["grip_episodes_held"]) == 3
    assert 0 <= outcome["best"]["index"] < outcome["repertoire_size"]
    assert sorted(stages["grip_hands"]) == ["hand-1", "hand-2"]
    q = np.asarray(outcome["policy"]["grip_q"])
    assert q.shape == (90, len(GRIP_ACTIONS)) and np.isfinite(q).all()
    assert outcome["policy"]["config"]["grip"]["enabled"] is True
    assert "grip_moves" in outcome["execution"]  # the grasp went the grip's way
    # the per-finger tables trained while the hand grasped, and went out with the outcome
    fingers = np.asarray(outcome["policy"]["q"])
    assert fingers.shape[0] == 5 and np.abs(fingers).sum() > 0
    assert stages["finger_train_s"] > 0 and stages["td_updates"] > 0
    # where the primary response's time went, in order, adding up to its latency
    assert stages["repertoire_s"] > stages["evaluate_s"] > 0 and stages["grasp_s"] > 0
    parts = stages["repertoire_s"] + stages["train_s"] + stages["grasp_s"]
    assert parts <= outcome["latency_s"] + 0.05 and parts > 0.8 * outcome["latency_s"]

    again = glove.teach("cube")  # the same demonstration: recalled with its stored policy
    recall = glove.wait("recall", again, 20)
    assert recall["hit"] is True
    np.testing.assert_allclose(np.asarray(recall["policy"]["grip_q"]), q, atol=1e-6)
    second = glove.wait("outcome", again, 60)
    assert second["response"] == "secondary"
    assert "grip_moves" in second["execution"], second["execution"]


def test_an_antibody_that_held_everywhere_skips_the_episodes_on_the_live_trainer(
    procs, glove, tmp_path  # noqa: F811 (the imported fixture)
) -> None:
    # skip once the antibody held on one placement: the cube's best always has
    _, outcome = _teach_cube(procs, glove, tmp_path, 1, "--grasp.grip.skip_if_held", "1")
    stages = outcome["stages"]
    assert stages["grip_episodes"] == 0 and stages["grip_hands"] == [], stages
    assert "grip: no episodes" in procs.log("trainer")
    q = np.asarray(outcome["policy"]["grip_q"])
    assert q.shape == (90, len(GRIP_ACTIONS))  # the table the trials taught, sent all the same
    assert "grip_moves" in outcome["execution"]


def test_with_grip_off_the_live_trainer_grasps_with_the_per_finger_tables(
    procs, glove, tmp_path  # noqa: F811 (the imported fixture)
) -> None:
    _, outcome = _teach_cube(procs, glove, tmp_path, 1, "--grasp.grip.enabled", "false")
    assert outcome["policy"].get("grip_q") is None
    assert outcome["execution"]["grip_moves"] == [] and outcome["execution"]["steps"] > 0
    assert "grip_episodes" not in outcome["stages"]
    assert outcome["stages"]["finger_train_s"] > 0
    assert outcome["stages"]["train_s"] >= outcome["stages"]["finger_train_s"]
