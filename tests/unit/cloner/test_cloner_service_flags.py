"""Every CloneConfig field is a cloner flag and a --config key, and a bad value stops the
cloner before it starts, naming the flag or the file's key as given."""

from __future__ import annotations

from dataclasses import fields

import pytest

from services.cloner import service
from services.cloner.cloning import CloneConfig
from shared.runner import parse_service_args, service_parser


def _parser():
    parser = service_parser("cloner", "test")
    service.add_args(parser)
    return parser


def test_every_operator_setting_is_reachable_from_flags_and_files(tmp_path):
    assert {f"clone.{f.name}" for f in fields(CloneConfig)} <= {a.dest for a in _parser()._actions}
    path = tmp_path / "cloner.toml"
    path.write_text("clones = 200\n[clone]\nhypermutation = true\np_substring = 0.1\n")
    cfg = service.clone_config(parse_service_args(_parser(), ["--config", str(path),
                                                              "--clone.n", "300"]))
    assert (cfg.n, cfg.hypermutation, cfg.p_substring) == (300, True, 0.1)
    assert service.clone_config(parse_service_args(_parser(), [])) == CloneConfig()


@pytest.mark.parametrize("argv, says", [
    (["--clones", "0"], "--clones 0: n (clones per antigen) must be an integer >= 1"),
    (["--angle-sigma", "nan"], "--angle-sigma nan: angle_sigma_deg must be finite"),
    (["--seed", "-1"], "--seed -1: seed must be None or an integer >= 0"),
    (["--clone.regeneration", "magic"], "--clone.regeneration magic: regeneration must be"),
])
def test_a_bad_setting_stops_the_cloner_before_it_starts(argv, says, capsys):
    with pytest.raises(SystemExit) as exc:
        service.main(argv + ["--connect", "tcp/127.0.0.1:9"])
    assert exc.value.code == 2 and says in capsys.readouterr().err


def test_a_bad_file_value_names_the_file_and_key(tmp_path, capsys):
    path = tmp_path / "cloner.toml"
    path.write_text("clones = 0\n")
    with pytest.raises(SystemExit):
        service.main(["--config", str(path), "--connect", "tcp/127.0.0.1:9"])
    assert f"config file {path} key clones 0: n (clones" in capsys.readouterr().err
