"""Every flag of every service reads from a --config file as it does from the command line:
an on/off flag's `true` once read as off, and a repeatable flag's list as one string."""

from __future__ import annotations

import argparse
import importlib
import json

import pytest

from shared.runner import parse_service_args, service_parser

SERVICES = ("glove", "cloner", "evaluator", "trainer", "memory", "hand", "hand.bridge")
REQUIRED = {"hand.bridge": {"port": "/dev/ttyACM0"}}  # flags without a default


def parser_of(service: str) -> argparse.ArgumentParser:
    parser = service_parser(service, "test")
    module = f"services.{service}" if "." in service else f"services.{service}.service"
    importlib.import_module(module).add_args(parser)
    return parser


def file_settings(parser: argparse.ArgumentParser) -> dict:
    """Each flag that has a default, under its file key, with that default (flipped for an
    on/off flag, so that the file's value is not what the parser would give anyway)."""
    out = {}
    for action in parser._actions:
        if not action.option_strings or action.dest in ("help", "config"):
            continue
        if action.default in (None, argparse.SUPPRESS):
            continue
        key = action.option_strings[0].lstrip("-")
        value = action.default
        if action.nargs == 0:
            value = not value
        elif isinstance(value, tuple):
            value = list(value)
        out[key] = value
    return out


def flags_for(parser: argparse.ArgumentParser, settings: dict) -> list[str]:
    """The same settings as a command line."""
    actions = {a.option_strings[0].lstrip("-"): a for a in parser._actions if a.option_strings}
    argv = []
    for key, value in settings.items():
        action = actions[key]
        if isinstance(action, argparse.BooleanOptionalAction):
            argv.append(f"--{key}" if value else f"--no-{key}")
        elif action.nargs == 0:
            if value == action.const:
                argv.append(f"--{key}")
        elif isinstance(value, list):
            for v in value:
                argv += [f"--{key}", str(v)]
        else:
            argv.append(f"--{key}={value}")
    return argv


@pytest.mark.parametrize("service", SERVICES)
def test_a_settings_file_gives_what_the_same_flags_give(service, tmp_path):
    parser = parser_of(service)
    settings = file_settings(parser)
    assert settings, "no flag with a default"
    settings.update(REQUIRED.get(service, {}))
    path = tmp_path / f"{service}.json"
    path.write_text(json.dumps(settings))
    from_file = vars(parse_service_args(parser_of(service), ["--config", str(path)]))
    from_flags = vars(parse_service_args(parser_of(service), flags_for(parser, settings)))
    for dest in from_flags:
        if dest.startswith("_") or dest == "config":
            continue
        assert from_file[dest] == from_flags[dest], (service, dest)


def test_a_required_flag_comes_from_the_file_or_the_command_line(tmp_path, capsys):
    path = tmp_path / "bridge.toml"
    path.write_text('port = "/dev/ttyACM3"\n')
    args = parse_service_args(parser_of("hand.bridge"), ["--config", str(path)])
    assert args.port == "/dev/ttyACM3"
    args = parse_service_args(parser_of("hand.bridge"), ["--config", str(path), "--port", "x"])
    assert args.port == "x"
    path.write_text("rate = 10\n")
    with pytest.raises(SystemExit):
        parse_service_args(parser_of("hand.bridge"), ["--config", str(path)])
    assert "required: --port" in capsys.readouterr().err
    with pytest.raises(SystemExit):  # the parser is as it was: --port still required
        parse_service_args(parser_of("hand.bridge"), [])


@pytest.mark.parametrize("name, content, says", [
    ("bad.toml", b"\xff\xfeseed = 3\n", "not UTF-8 text"),
    ("json.toml", b'{"seed": 3}', "read as TOML for its name, but it is JSON; name it json.json"),
    ("twice.json", b'{"seed": 3, "seed": 4}', "key 'seed' is given twice"),
    ("inner.toml", b'config = "other.toml"\n', "a config file cannot name another"),
    ("both.toml", b"seed = 3\n[clone]\nseed = 4\n", "key clone.seed: config file"),
])
def test_a_settings_file_that_cannot_be_read_as_meant_is_named(name, content, says, tmp_path,
                                                               capsys):
    path = tmp_path / name
    path.write_bytes(content)
    with pytest.raises(SystemExit):
        parse_service_args(parser_of("cloner"), ["--config", str(path)])
    err = capsys.readouterr().err
    assert f"config file {path}" in err and says in err, err


def test_two_config_files_are_refused_not_one_dropped(tmp_path, capsys):
    (tmp_path / "a.toml").write_text("seed = 3\n")
    (tmp_path / "b.toml").write_text("seed = 4\n")
    with pytest.raises(SystemExit):
        parse_service_args(parser_of("cloner"), ["--config", str(tmp_path / "a.toml"),
                                                 f"--config={tmp_path / 'b.toml'}"])
    assert "--config is given more than once" in capsys.readouterr().err


def test_the_gloves_one_source_holds_for_file_values_too(tmp_path, capsys):
    """--teacher and --port may not both be given; from the file they were both taken."""
    path = tmp_path / "glove.toml"
    path.write_text('teacher = "cube:0.05"\nport = "/dev/null"\n')
    with pytest.raises(SystemExit):
        parse_service_args(parser_of("glove"), ["--config", str(path)])
    assert "cannot both be given" in capsys.readouterr().err
    path.write_text('port = "/dev/null"\n')
    with pytest.raises(SystemExit):
        parse_service_args(parser_of("glove"), ["--config", str(path), "--teacher", "cube:0.05"])
    err = capsys.readouterr().err
    assert f"config file {path} key port and --teacher cannot both be given" in err, err
    path.write_text('teacher = "cube:0.05"\n')  # one source, from the file: fine
    assert parse_service_args(parser_of("glove"), ["--config", str(path)]).teacher == "cube:0.05"


@pytest.mark.parametrize("service", SERVICES)
def test_no_flag_is_taken_from_an_abbreviation(service, capsys):
    parser = parser_of(service)
    longest = max((o for a in parser._actions for o in a.option_strings), key=len)
    with pytest.raises(SystemExit):
        parse_service_args(parser, [longest[:-2], "1"] + [
            f"--{k}={v}" for k, v in REQUIRED.get(service, {}).items()])
    assert f"unrecognized arguments: {longest[:-2]} 1" in capsys.readouterr().err


def test_a_bad_flag_is_one_line_not_the_whole_usage(capsys):
    with pytest.raises(SystemExit) as exc:
        parse_service_args(parser_of("trainer"), ["--grasp.sqeeze.enabled", "false"])
    err = capsys.readouterr().err
    assert exc.value.code == 2 and "usage:" not in err and len(err.splitlines()) == 2, err
    assert "unrecognized arguments: --grasp.sqeeze.enabled false" in err


def test_no_number_of_any_settings_dataclass_takes_inf_or_nan():
    """A setting is a finite number: inf was accepted by 42 of the trainer's and passed its
    checks (`inf >= 0`), to fail, if at all, in the middle of a grasp."""
    import math

    from services.cloner.cloning import CloneConfig
    from services.evaluator.selection import SelectionConfig
    from services.memory.recall import MemoryConfig
    from services.trainer.config import GraspConfig
    from shared.reward import RewardConfig
    from shared.runner import _apply, _leaves

    taken = []
    for cls in (GraspConfig, SelectionConfig, CloneConfig, MemoryConfig, RewardConfig):
        for path, _, default in _leaves(cls, cls()):
            if isinstance(default, float):
                for value in (math.inf, -math.inf, math.nan):
                    try:
                        _apply(cls(), {path: value})
                        taken.append((cls.__name__, ".".join(path), value))
                    except (ValueError, TypeError):
                        pass
    assert not taken, taken
