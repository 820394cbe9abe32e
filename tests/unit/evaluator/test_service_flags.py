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
    assert cfg.confirm_rounds == ((6, 1), (3, 2))
    assert (cfg.robust_radius, cfg.patience, cfg.closure_step_deg, cfg.trial_budget) == (
        0.5, 3, 0.0, 64)
    assert selection_config(_parse("--confirm-rounds", "none")).confirm_rounds == ()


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
