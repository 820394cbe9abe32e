"""The evaluator's flags reach its SelectionConfig, and a bad one stops it before it starts."""

from __future__ import annotations

import argparse

import pytest

from services.evaluator.selection import SelectionConfig
from services.evaluator.service import add_args, main, selection_config


def _parse(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    add_args(parser)
    return parser.parse_args(list(argv))


def test_defaults_are_the_selection_defaults():
    assert selection_config(_parse()) == SelectionConfig()


def test_flags_reach_the_config():
    cfg = selection_config(
        _parse("--confirm-rounds", "6x1,3x2", "--robust-radius", "0.5", "--patience", "3",
               "--closure-step", "0", "--trial-budget", "64")
    )
    assert cfg.confirmation.rounds == ((6, 1), (3, 2))
    assert (cfg.robust_radius, cfg.patience, cfg.closure_drift.step_deg, cfg.trial_budget) == (
        0.5, 3, 0.0, 64)
    assert selection_config(_parse("--confirm-rounds", "none")).confirmation.applied == ()


@pytest.mark.parametrize(
    "argv, says",
    [
        (["--confirm-rounds", "8x0"], "confirm rounds must look like"),
        (["--confirm-rounds", "eight"], "confirm rounds must look like"),
        (["--robust-radius", "-1"], "robust_radius"),
        (["--affinity-threshold", "nan"], "affinity_threshold"),
    ],
)
def test_a_bad_flag_is_named_before_the_service_starts(argv, says, capsys):
    with pytest.raises(SystemExit) as exc:
        main(argv + ["--connect", "tcp/127.0.0.1:9"])
    assert exc.value.code == 2
    assert says in capsys.readouterr().err


def test_every_selection_field_has_a_flag():
    from dataclasses import fields, is_dataclass

    parser = argparse.ArgumentParser()
    add_args(parser)
    dests = {a.dest for a in parser._actions}
    leaves = set()
    for f in fields(SelectionConfig):
        group = getattr(SelectionConfig(), f.name)
        names = [f"{f.name}.{g.name}" for g in fields(group)] if is_dataclass(group) else [f.name]
        leaves |= {f"selection.{n}" for n in names}
    assert leaves <= dests
    assert len(leaves) == 28 and {"selection.release_on_break.enabled",
                                  "selection.suppression_growth.factor"} <= leaves


def test_the_generic_flags_reach_the_config_and_the_short_ones_win():
    cfg = selection_config(_parse(
        "--selection.suppression_radius", "0.25", "--selection.stop_when_all_pass", "true",
        "--selection.min_expected_reward", "0.3", "--selection.drift_levels", "0,1.5",
        "--selection.confirm_rounds", "3x1,1x2", "--selection.repertoire_size", "none",
        "--selection.top_k", "7", "--top-k", "9",
    ))
    assert (cfg.suppression_radius, cfg.stop_when_all_pass.enabled, cfg.min_expected_reward) == (
        0.25, True, 0.3)
    assert cfg.closure_drift.levels == (0.0, 1.5) and cfg.confirmation.rounds == ((3, 1), (1, 2))
    assert cfg.repertoire_size is None and cfg.top_k == 9
    cfg = selection_config(_parse("--selection.release_on_break.enabled", "false",
                                  "--selection.suppression_growth.enabled", "true",
                                  "--selection.confirmation.rounds", "2x1"))
    assert not cfg.release_on_break.enabled and cfg.suppression_growth.applied == 2.0
    assert cfg.confirmation.rounds == ((2, 1),)


@pytest.mark.parametrize("argv, group, field, value", [
    (["--selection.release_on_break", "false"], "release_on_break", "enabled", False),
    (["--selection.squeeze_on_drop", "true"], "squeeze_on_drop", "enabled", True),
    (["--selection.squeeze_short_only", "true"], "squeeze_on_drop", "short_only", True),
    (["--selection.affinity_growth", "1"], "affinity_growth", "factor", 1.0),
    (["--selection.closure_step_deg", "4"], "closure_drift", "step_deg", 4.0),
    (["--selection.best_from_pool", "false"], "best_from_pool", "enabled", False),
    (["--selection.suppression_growth", "2"], "suppression_growth", "enabled", True),
    (["--selection.suppression_growth", "3", "--selection.suppression_growth.enabled", "false"],
     "suppression_growth", "enabled", False),
])
def test_the_flat_flags_of_before_the_rule_groups_still_set_them(argv, group, field, value):
    """docs/RESULTS.md's recorded commands use them; `--selection.suppression_growth 2` (the
    factor 1 was off) also switches its group on; the last flag typed wins."""
    cfg = selection_config(_parse(*argv))
    assert getattr(getattr(cfg, group), field) == value


def test_a_flat_key_and_its_group_s_field_in_one_file_are_refused(tmp_path, capsys):
    from shared.runner import parse_service_args, service_parser

    parser = service_parser("evaluator", "test")
    add_args(parser)
    path = tmp_path / "evaluator.toml"
    path.write_text("[selection]\nsuppression_growth = 2\n")
    assert selection_config(parse_service_args(parser, ["--config", str(path)])
                            ).suppression_growth.applied == 2.0
    path.write_text('"selection.suppression_growth.enabled" = false\n'
                    "[selection]\nsuppression_growth = 2\n")
    with pytest.raises(SystemExit):
        parse_service_args(parser, ["--config", str(path)])
    err = capsys.readouterr().err
    assert "key selection.suppression_growth: config file" in err
    assert "key selection.suppression_growth.enabled sets the same setting" in err
    path.write_text("[selection]\nrelease_on_break = false\n"
                    "[selection.release_on_break]\nenabled = true\n")
    with pytest.raises(SystemExit):
        parse_service_args(parser, ["--config", str(path)])
    assert "a key and a table of one name" in capsys.readouterr().err


def test_a_config_file_sets_the_evaluator_and_the_flags_win(tmp_path, capsys):
    from shared.runner import parse_service_args, service_parser

    path = tmp_path / "evaluator.toml"
    path.write_text('jitter = 0.002\n[selection]\ntop_k = 6\nconfirm_rounds = [[2, 1]]\n'
                    'stop_when_all_pass = true\n')
    parser = service_parser("evaluator", "test")
    add_args(parser)
    args = parse_service_args(parser, ["--config", str(path), "--selection.top_k", "5"])
    cfg = selection_config(args)
    assert args.jitter == 0.002 and cfg.top_k == 5 and cfg.confirmation.rounds == ((2, 1),)
    assert cfg.stop_when_all_pass.enabled is True
    path.write_text('[selection]\nsensed_weight = 2.0\n')
    args = parse_service_args(parser, ["--config", str(path)])
    with pytest.raises(ValueError, match=f"config file {path} key selection.sensed_weight 2.0"):
        selection_config(args)


@pytest.mark.parametrize("text, says", [
    ('{"selection": {"top_k": "many"}}', "key selection.top_k: expected a whole number"),
    ('{"selection": {"no_such": 1}}', "unknown key 'selection.no_such'"),
    ('{"jiter": 0.1}', "unknown key 'jiter'"),
    ("not = [valid", "not JSON or TOML"),
])
def test_a_bad_config_file_is_named_before_the_service_starts(tmp_path, text, says, capsys):
    path = tmp_path / "bad.conf"
    path.write_text(text)
    with pytest.raises(SystemExit) as exc:
        main(["--config", str(path), "--connect", "tcp/127.0.0.1:9"])
    assert exc.value.code == 2
    assert says in capsys.readouterr().err


def test_a_bad_generic_flag_is_named(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--selection.patience", "0", "--connect", "tcp/127.0.0.1:9"])
    assert exc.value.code == 2 and "--selection.patience 0: " in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["--selection.best_from_pool", "maybe", "--connect", "tcp/127.0.0.1:9"])
    assert "expected true or false, got 'maybe'" in capsys.readouterr().err


@pytest.mark.parametrize("value", [True, False])
def test_a_settings_file_s_on_off_flag_reads_as_written(tmp_path, value):
    """--yield-to-primary / --no-yield-to-primary: `true` in the file was read as off."""
    from shared.runner import parse_service_args, service_parser

    path = tmp_path / "evaluator.toml"
    path.write_text(f"yield-to-primary = {str(value).lower()}\n")
    parser = service_parser("evaluator", "test")
    add_args(parser)
    assert parse_service_args(parser, ["--config", str(path)]).yield_to_primary is value


def test_a_settings_file_s_repeatable_flag_takes_a_list_and_the_flags_add_to_it(tmp_path):
    """--connect and --cfg from a file: a TOML list was read as one string, and the same flag
    on the command line then crashed on it."""
    from shared.runner import parse_service_args, service_parser

    path = tmp_path / "evaluator.toml"
    path.write_text('connect = ["tcp/10.0.0.1:7447", "tcp/10.0.0.2:7447"]\n'
                    "cfg = 'scouting/multicast/enabled:false'\n")
    parser = service_parser("evaluator", "test")
    add_args(parser)
    args = parse_service_args(parser, ["--config", str(path)])
    assert args.connect == ["tcp/10.0.0.1:7447", "tcp/10.0.0.2:7447"]
    assert args.cfg == [("scouting/multicast/enabled", "false")]  # as --cfg parses it
    args = parse_service_args(parser, ["--config", str(path), "--connect", "tcp/10.0.0.3:7447"])
    assert args.connect == ["tcp/10.0.0.1:7447", "tcp/10.0.0.2:7447", "tcp/10.0.0.3:7447"]


def test_a_short_flag_is_the_same_setting_as_its_long_one_in_flags_and_files(tmp_path, capsys):
    """--top-k is --selection.top_k: a flag typed wins over either name in the file, one file
    may not set it twice, a file's native list reaches --confirm-rounds, and an error names
    the flag as typed."""
    from shared.runner import parse_service_args, service_parser

    parser = service_parser("evaluator", "test")
    add_args(parser)
    path = tmp_path / "evaluator.toml"
    path.write_text("top_k = 3\nconfirm_rounds = [[8, 1], [4, 2]]\n")
    cfg = selection_config(parse_service_args(parser, ["--config", str(path),
                                                       "--selection.top_k", "5"]))
    assert cfg.top_k == 5 and cfg.confirmation.rounds == ((8, 1), (4, 2))
    path.write_text("top_k = 3\n[selection]\ntop_k = 4\n")
    with pytest.raises(SystemExit):
        parse_service_args(parser, ["--config", str(path)])
    assert "key selection.top_k: config file" in capsys.readouterr().err
    path.write_text("confirm_rounds = 8\n")  # a number where rounds go: named, no traceback
    with pytest.raises(SystemExit):
        parse_service_args(parser, ["--config", str(path)])
    assert "key confirm_rounds: confirm rounds must look like 8x1,4x2" in capsys.readouterr().err
    path.write_text("no-yield-to-primary = true\n")  # not read as the opposite of what it says
    with pytest.raises(SystemExit):
        parse_service_args(parser, ["--config", str(path)])
    assert "unknown key 'no-yield-to-primary'" in capsys.readouterr().err
    for argv, says in [
        (["--generations", "3", "--selection.max_generations", "0"],
         "--selection.max_generations 0: max_generations must be"),  # the flag that gave 0
        (["--generations", "0"], "--generations 0: max_generations must be"),
        (["--trial-timeout", "0"], "--trial-timeout must be a finite number > 0, got 0.0"),
        (["--batch-deadline", "nan"], "--batch-deadline must be a finite number > 0, got nan"),
        (["--jitter", "-0.1"], "--jitter must be a finite number >= 0"),
        (["--top", "3"], "unrecognized arguments: --top 3"),  # no abbreviations
    ]:
        with pytest.raises(SystemExit) as exc:
            main(argv + ["--connect", "tcp/127.0.0.1:9"])
        assert exc.value.code == 2 and says in capsys.readouterr().err, argv


def test_the_task_reward_is_a_setting_of_the_evaluator_and_the_trainer(tmp_path, capsys):
    """Section 7's reward is still under experimentation: both services take it, field by
    field, a per-finger band as one value or five."""
    from services.trainer import service as trainer
    from shared.reward import RewardConfig
    from shared.runner import config_from_flags, parse_service_args, service_parser

    path = tmp_path / "reward.toml"
    path.write_text("[reward]\nangle_weight = 0.5\ntarget_low_n = [2, 1, 1, 1, 1]\n")
    for module in (trainer, None):
        parser = service_parser("svc", "test")
        (module.add_args if module else add_args)(parser)
        args = parse_service_args(parser, ["--config", str(path), "--reward.target_high_n", "4"])
        cfg = config_from_flags(args, "reward", RewardConfig)
        assert cfg.angle_weight == 0.5 and cfg.target_low_n == (2.0, 1.0, 1.0, 1.0, 1.0)
        assert cfg.target_high_n == (4.0,) * 5
    with pytest.raises(SystemExit) as exc:
        main(["--reward.damage_margin", "2", "--connect", "tcp/127.0.0.1:9"])
    assert exc.value.code == 2 and "--reward.damage_margin 2.0: damage_margin" in \
        capsys.readouterr().err
