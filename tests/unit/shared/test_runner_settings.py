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
