"""Every trainer rule is a named group with `enabled`: ablate switches groups off by name, each
switched-off rule really stops acting, and every setting is reachable from the trainer's flags
and from a --config file, with a bad value named."""

from __future__ import annotations

import argparse
import dataclasses
from dataclasses import replace

import numpy as np
import pytest

from services.trainer import service
from services.trainer.config import (
    RULE_GROUPS,
    BalanceRule,
    GraspConfig,
    GripRule,
    PreshapeRule,
    ablate,
    enabled_rules,
)
from services.trainer.goals import choose_goal, make_goal_spec, sensed_goal
from services.trainer.handmodel import HandModel
from services.trainer.execute import execute
from services.trainer.policy import GraspPolicy, _pushed_floor, _remember
from services.trainer.training import train_grasp_policy
from shared.ranges import DAMAGE_FORCE_N
from shared.runner import parse_service_args, service_parser

STIFF = HandModel([35, 45, 48, 47, 44], [0.3, 0.25, 0.22, 0.25, 0.2], 0.05)
SOFT = HandModel([25, 28, 28, 28, 26], [0.17, 0.045, 0.04, 0.045, 0.05], 0.3)
FAST = GraspConfig(td=replace(GraspConfig().td, episodes=300))


def test_the_rule_groups_and_ablate():
    assert RULE_GROUPS == ("sensed_goal", "wrap", "goal_caps", "balance", "contact_estimate",
                           "push_floor", "cycle_damping", "squeeze", "shield", "preshape",
                           "grip")
    cfg = GraspConfig(balance=BalanceRule(enabled=True, fraction=0.7),
                      preshape=PreshapeRule(enabled=True), grip=GripRule(enabled=True))
    assert enabled_rules(cfg) == RULE_GROUPS
    off_by_default = ("balance", "preshape")
    assert enabled_rules(GraspConfig()) == tuple(n for n in RULE_GROUPS if n not in off_by_default)
    off = ablate(cfg, "balance,squeeze")
    assert enabled_rules(off) == tuple(n for n in RULE_GROUPS if n not in ("balance", "squeeze"))
    assert off.balance.fraction == 0.7 and off.tol_force_n == cfg.tol_force_n  # kept
    assert ablate(cfg, ["shield"]).shield.in_training is False
    assert enabled_rules(ablate(cfg, RULE_GROUPS)) == ()
    assert ablate(cfg, []) == cfg
    on = ablate(GraspConfig(), "balance,preshape", enabled=True)  # --enable: off by default
    assert on.balance.enabled and enabled_rules(on) == RULE_GROUPS
    assert ablate(ablate(cfg, ["shield"]), ["shield"], enabled=True).shield.in_training is True
    with pytest.raises(ValueError, match="unknown rule group 'squeze'; known: sensed_goal"):
        ablate(cfg, ["squeze"])


def test_goal_rules_stop_acting_when_ablated():
    cfg = GraspConfig(balance=BalanceRule(enabled=True))  # off by default
    goal = np.array([[40, 12.0], [55, 2.0], [30, 0.0], [80, 0.1], [60, 1.0]])
    spec = make_goal_spec(goal, STIFF, cfg)
    assert spec.target[0, 1] == pytest.approx(cfg.balance.fraction * 3.0)
    no_balance = make_goal_spec(goal, STIFF, ablate(cfg, ["balance"]))
    assert no_balance.target[0, 1] == pytest.approx(0.9 * DAMAGE_FORCE_N[0] - 1.0)  # the cap
    uncapped = make_goal_spec(goal, STIFF, ablate(cfg, ["balance", "goal_caps"]))
    assert uncapped.target[0, 1] == 12.0  # past the safe force: only the shield guards now
    passed = {"success": True, "damage": False, "flex_deg": [30.0] * 5, "fsr_n": [2.0] * 5}
    assert sensed_goal(goal, passed, cfg)[:, 0].tolist() == [30.0] * 5
    assert sensed_goal(goal, passed, ablate(cfg, ["sensed_goal"])).tolist() == goal.tolist()


def test_the_wrap_rule_stops_acting_when_ablated():
    cfg, force = GraspConfig(), np.array([2.0, 1.0, 1.0, 1.0, 1.0])
    cfg = replace(cfg, wrap=replace(cfg.wrap, with_grip=True))  # it chooses with grip on too
    held = SOFT.contact_deg + SOFT.compliance * force / SOFT.stiffness
    wrap = held + np.array([0.0, 0.0, 15.0, 20.0, 0.0])
    trials = [{"success": True, "damage": False, "flex_deg": list(f), "fsr_n": list(force)}
              for f in (wrap, held)]
    antibodies = [np.column_stack([np.full(5, 60.0), force])] * 2
    assert choose_goal(antibodies, trials, 0, [0.9, 0.8], SOFT, cfg) == 1
    assert choose_goal(antibodies, trials, 0, [0.9, 0.8], SOFT, ablate(cfg, ["wrap"])) == 0
    two = GraspConfig(wrap=replace(cfg.wrap, allowed_fingers=2))
    assert choose_goal(antibodies, trials, 0, [0.9, 0.8], SOFT, two) == 0
    # with_grip false: while rule grip is on (its closure does not use the per-finger fit)
    # the evaluator's best is kept; with grip off the rule chooses as before
    not_with_grip = replace(cfg, wrap=replace(cfg.wrap, with_grip=False))
    assert choose_goal(antibodies, trials, 0, [0.9, 0.8], SOFT, not_with_grip) == 0
    grip_off = ablate(not_with_grip, ["grip"])
    assert choose_goal(antibodies, trials, 0, [0.9, 0.8], SOFT, grip_off) == 1


def test_run_time_rules_stop_acting_when_ablated():
    cfg = GraspConfig()
    safe = 0.9 * DAMAGE_FORCE_N
    cmd, flex, force = np.full(5, 30.0), np.full(5, 36.0), np.full(5, 2.0)
    assert np.all(_pushed_floor(cmd - 8.0, cmd, flex, force, safe, cfg) == 30.0)
    off = ablate(cfg, ["push_floor"])
    assert np.all(_pushed_floor(cmd - 8.0, cmd, flex, force, safe, off) == 22.0)
    contact = np.ones(5, bool)
    args = (np.zeros(5, bool), np.zeros(5), np.full(5, 30.0), np.zeros(5), contact,
            np.full(5, 25.0), np.full(5, 6.0), 0.3)
    assert np.all(_remember(*args)[1] == 5.0)  # free past contact: the object is further on
    assert np.all(_remember(*args, estimate=False)[1] == 0.0)


def test_training_and_policy_follow_the_rules():
    goal = np.array([[60, 4.0], [55, 1.2], [55, 1.2], [55, 1.2], [55, 1.0]])
    on, _ = train_grasp_policy(goal, SOFT, FAST, seed=1)
    off, log = train_grasp_policy(goal, SOFT, ablate(FAST, ["shield", "contact_estimate"]),
                                  seed=1)
    assert on.shield and not off.shield and not np.array_equal(on.q, off.q)
    back = GraspPolicy.from_message(off.to_message())
    assert back.config == off.config and not back.config.contact_estimate.enabled
    squeezeless = GraspPolicy(on.q, on.spec, ablate(FAST, ["squeeze"]))
    assert squeezeless.squeeze(np.full(5, 30.0), np.zeros(5), np.full(5, 40.0))[1] is True


def test_a_policy_stored_before_the_rule_groups_still_loads():
    flat = {k: v for k, v in GraspConfig().to_dict().items() if k not in RULE_GROUPS + ("fit",)}
    flat |= {"damp_cycles": False, "push_margin_deg": 3.0, "balance_fraction": 0.6,
             "squeeze_below_n": 0.2, "squeeze_steps": 5, "slip_drop_n": 0.05,
             "give_way_deg": 0.5, "wrap_gap_deg": 12.0, "shield_in_training": True,
             "shield_stiffness_margin": 0.5}
    del flat["free_force_edges_n"]
    cfg = GraspConfig.from_dict(flat)
    assert not cfg.cycle_damping.enabled and cfg.push_floor.margin_deg == 3.0
    assert cfg.balance.fraction == 0.6 and cfg.squeeze.steps == 5 and cfg.wrap.gap_deg == 12.0
    assert GraspConfig.from_dict(cfg.to_dict()) == cfg
    with pytest.raises(ValueError, match="unknown field"):
        GraspConfig.from_dict(cfg.to_dict() | {"no_such_rule": 1})


def _trainer_args(*argv: str) -> argparse.Namespace:
    parser = service_parser("trainer", "test")
    service.add_args(parser)
    return parse_service_args(parser, list(argv))


def _leaves(obj, prefix=""):
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        if dataclasses.is_dataclass(value):
            yield from _leaves(value, f"{prefix}{f.name}.")
        else:
            yield prefix + f.name


def test_every_grasp_setting_has_a_flag():
    parser = service_parser("trainer", "test")
    service.add_args(parser)
    dests = {a.dest for a in parser._actions}
    leaves = set(_leaves(GraspConfig()))
    assert len(leaves) > 50 and {f"grasp.{n}" for n in leaves} <= dests
    assert service.grasp_config(_trainer_args()) == GraspConfig()


def test_flags_and_a_config_file_reach_the_grasp_config(tmp_path):
    cfg = service.grasp_config(_trainer_args(
        "--grasp.squeeze.enabled", "false", "--grasp.balance.fraction", "0.6",
        "--grasp.td.episodes", "100", "--grasp.flex_edges_deg=-10,0,10",
        "--grasp.fine_step_bounds_deg", "0.5,1.5", "--grasp.fit.noise", "0.2,0.01"))
    assert not cfg.squeeze.enabled and cfg.balance.fraction == 0.6 and cfg.td.episodes == 100
    assert cfg.flex_edges_deg == (-10.0, 0.0, 10.0) and cfg.fine_step_bounds_deg == (0.5, 1.5)
    assert cfg.fit.noise == (0.2, 0.01)
    path = tmp_path / "trainer.json"
    path.write_text('{"algorithm": "qlearning", "seed": 4, "grasp": {"wrap": {"enabled": false},'
                    ' "td": {"mu": 0.2}, "force_edges_n": [-1, 1]}}')
    args = _trainer_args("--config", str(path), "--grasp.td.mu", "0.25")
    cfg = service.grasp_config(args)
    assert (args.algorithm, args.seed) == ("qlearning", 4)
    assert not cfg.wrap.enabled and cfg.td.mu == 0.25 and cfg.force_edges_n == (-1.0, 1.0)


@pytest.mark.parametrize("argv, says", [
    (["--grasp.squeeze.steps", "-1"],
     "--grasp.squeeze.steps -1: squeeze.steps must be a finite number >= 0"),
    (["--grasp.goal_caps.damage_margin_n", "inf"], "goal_caps.damage_margin_n must be a finite"),
    (["--grasp.grip.w_sim", "nan"], "grip.w_sim must be a finite number >= 0, got nan"),
    (["--grasp.grip.prior_hold=-inf"], "grip.prior_hold must be a finite number"),
    (["--grasp.grip.compare_confidence", "7"], "grip.compare_confidence must be in [0.5, 1)"),
    (["--grasp.grip.compare", "-1"], "grip.compare must be a whole number >= 0"),
    (["--grasp.grip.compare_candidates", "0"], "grip.compare_candidates must be a whole"),
    (["--jitter", "nan"], "--jitter must be a finite number >= 0, got nan"),
    (["--seed", "-1"], "--seed must be a finite number >= 0, got -1"),
    (["--grasp.squeeze.enabled", "perhaps"], "expected true or false, got 'perhaps'"),
    (["--grasp.td.mu", "0"], "--grasp.td.mu 0.0: "),
    (["--grasp.balance.fraction", "0"], "balance.fraction must be a finite number > 0"),
    (["--grasp.flex_edges_deg", "3,1"], "grasp.flex_edges_deg must be strictly increasing"),
    (["--algorithm", "td-lambda"], "invalid choice: 'td-lambda'"),
])
def test_a_bad_grasp_setting_is_named_before_the_service_starts(argv, says, capsys):
    with pytest.raises(SystemExit) as exc:
        service.main(argv + ["--connect", "tcp/127.0.0.1:9"])
    assert exc.value.code == 2
    assert says in capsys.readouterr().err


def test_a_bad_config_file_value_names_the_file_and_key(tmp_path, capsys):
    path = tmp_path / "trainer.toml"
    path.write_text("[grasp.squeeze]\nsteps = -2\n")
    with pytest.raises(SystemExit):
        service.main(["--config", str(path), "--connect", "tcp/127.0.0.1:9"])
    assert f"config file {path} key grasp.squeeze.steps -2: squeeze.steps" in \
        capsys.readouterr().err
    path.write_text('algorithm = "td-lambda"\n')
    with pytest.raises(SystemExit):
        service.main(["--config", str(path), "--connect", "tcp/127.0.0.1:9"])
    assert "key algorithm: 'td-lambda' is not one of sarsa, qlearning" in capsys.readouterr().err


class _Recorded:
    """A model hand that keeps every command it was sent."""

    def __init__(self, model: HandModel):
        self.model, self.sent, self.read = model, [], []

    def command(self, angles, force_limit=None):
        self.sent.append((np.array(angles, float), None if force_limit is None
                          else np.array(force_limit, float)))
        self.read.append(self.model.command(angles, force_limit))
        return self.read[-1]


def test_preshape_starts_the_loop_from_the_antibody_under_its_force_limits():
    antibody = np.array([[60.0, 3.0], [70.0, 1.5], [70.0, 1.5], [70.0, 1.5], [70.0, 1.0]])
    goal = np.array([[45.0, 1.2], [50.0, 0.6], [50.0, 0.6], [50.0, 0.6], [50.0, 0.5]])
    on = replace(FAST, preshape=PreshapeRule(enabled=True))
    policy, _ = train_grasp_policy(goal, STIFF, on, seed=1)
    policy.preshape = antibody
    hand = _Recorded(STIFF)
    run = execute(policy, hand)
    first_cmd, first_limit = hand.sent[0]
    np.testing.assert_array_equal(first_cmd, antibody[:, 0])
    np.testing.assert_array_equal(first_limit, antibody[:, 1])  # one force-limited closure
    # the loop goes on from where the servos stopped, not from the antibody's command
    sensed = hand.read[0]["flex_deg"]
    assert len(hand.sent) > 1 and np.any(antibody[:, 0] - sensed > 5.0)
    assert np.all(np.abs(hand.sent[1][0] - sensed) <= policy.spec.deltas.max(axis=1) + 1e-9)
    assert hand.sent[1][1] is None and not run.crossed_damage
    back = GraspPolicy.from_message(policy.to_message())
    np.testing.assert_array_equal(back.preshape, antibody)  # it travels with the policy
    policy.config = FAST  # off (the default): the loop starts from the open hand
    hand = _Recorded(STIFF)
    execute(policy, hand)
    np.testing.assert_array_equal(hand.sent[0][0], np.zeros(5))
    assert hand.sent[0][1] is None


def test_a_flag_given_over_the_config_file_is_named_as_the_flag(tmp_path, capsys):
    path = tmp_path / "trainer.toml"
    path.write_text("[grasp.squeeze]\nsteps = 3\n")
    with pytest.raises(SystemExit):
        service.main(["--config", str(path), "--grasp.squeeze.steps", "-2",
                      "--connect", "tcp/127.0.0.1:9"])
    err = capsys.readouterr().err
    assert "--grasp.squeeze.steps -2: squeeze.steps" in err and "config file" not in err


def test_every_rule_group_has_a_row_in_the_docs():
    """docs/sarsa.md, *Rule groups*: one table row per group, in RULE_GROUPS order."""
    import re
    from pathlib import Path

    text = (Path(__file__).parents[3] / "docs" / "sarsa.md").read_text()
    table = text.split("## Rule groups", 1)[1].split("\n## ", 1)[0]
    assert re.findall(r"^\| `([a-z_]+)`[ |(]", table, re.M) == list(RULE_GROUPS)
