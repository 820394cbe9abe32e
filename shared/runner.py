"""The service runner: one Zenoh session, a liveliness token, one handler at a time, clean stop.

zenoh-python calls each declaration's callback on a Python thread of its own, fed from the
network thread through an unbounded channel, so a handler running there never stalls the bus
and may itself query the bus. A message that finds the service idle (no handler running,
nothing queued) is decoded, validated and handled right there: no second thread hand-off,
which is most of what a message costs. One that finds it busy goes to a bounded work queue
that one worker thread drains in arrival order; a full queue holds a burst back for a while
rather than drop it. Handlers, timers and `call_soon` functions never run concurrently.
Every rejected message is reported on `<prefix>/errors/<service>` and logged, and the
service keeps running. SIGINT/SIGTERM set a stop event: declarations are undeclared, the
session closed, and the process exits 0.
"""

from __future__ import annotations

import argparse
import logging
import math
import os
import queue
import re
import signal
import sys
import threading
import time
import uuid
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any
from collections.abc import Callable, Iterable

import zenoh

from shared import codec, schemas
from shared.bus import BusConfig, BusError, add_bus_args, config_from_args, open_session
from shared.outbox import Outbox

log = logging.getLogger("coda")
MSGPACK = zenoh.Encoding(codec.MSGPACK)  # on every put and reply (shared/codec.py)
QUEUE_SIZE = 4096
QUEUE_WAIT_S = 2.0
# A thread waiting for the GIL gets it after this long (Python's default is 5 ms): a
# message handler then never waits behind a background thread (the memory's re-clustering)
# for whole 5 ms slices. Measured (the latencies of `coda bench speed`, two runs each):
# repeated-demonstration latency max 37-58 ms before, 16-17 ms after.
SWITCH_INTERVAL_S = 0.0005
# How long a message waits for a lost router (services reconnect within ~1.5 s of its return).
ROUTER_WAIT_S = 20.0


@dataclass(frozen=True)
class QueryRequest:
    """A query that carries its request in the selector: the key it asked for and its
    parameters (`a=1;b=2`, or `a=1&b=2` as URLs write them)."""

    key: str
    params: dict[str, str]


@dataclass(frozen=True)
class Reply:
    """A reply in a format of the handler's own (memory answers JSON for curl): the bytes, their
    encoding, the key to reply on (default: the query's); with `error` set, an error reply
    (the reason is reported on the errors key)."""

    payload: bytes
    encoding: str
    key: str | None = None
    error: str | None = None


def query_params(text: Any) -> dict[str, str]:
    """Selector parameters split on Zenoh's `;` and also on `&`, which URLs (curl through the
    REST plugin) and the docs' examples use: Zenoh alone reads `a=1&b=2` as a single `a`.
    A parameter given twice is refused (MessageError): which one was meant is not known."""
    out = {}
    for part in re.split("[;&]", str(text or "")):
        if part:
            key, _, value = part.partition("=")
            if key in out:
                raise schemas.MessageError(
                    f"parameter {_clip(key, 40)!r} is given twice in the selector; give it once"
                )
            out[key] = value
    return out


def _clip(text: str, n: int) -> str:
    return text if len(text) <= n else f"{text[: n - 3]}..."


def setup_logging(service: str) -> None:
    logging.basicConfig(
        level=os.environ.get("CODA_LOG", "INFO").upper(),
        format=f"%(asctime)s {service} %(levelname)s %(message)s",
        datefmt="%H:%M:%S",
        stream=sys.stderr,
    )


MAX_INSTANCE_ID = 100  # an id of the messages' kind, with room for what a glove adds to it


def _instance_id(text: str) -> str:
    """--id as every message's id field must be (shared.schemas ID), short enough that the
    ids made from it (a glove's `<id>-<8 hex>-<seq>`) are too: refused at start, not on every
    message it sends."""
    if len(text) > MAX_INSTANCE_ID:
        raise argparse.ArgumentTypeError(f"at most {MAX_INSTANCE_ID} characters, got {len(text)}")
    try:
        schemas.check_id(text)
    except schemas.MessageError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return text


class _ServiceParser(argparse.ArgumentParser):
    """A bad flag or setting is one line (and where the flags are listed), not a hundred lines
    of usage above it: under `coda up` the line is what its log shows."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message}\n({self.prog} --help lists its flags)\n")


def service_parser(
    service: str, description: str, module: str | None = None
) -> argparse.ArgumentParser:
    """The flags every service has; `module` (default: the service's name) is what
    `python -m services.MODULE` runs."""
    parser = _ServiceParser(  # no abbreviations: --top 3 is not taken for --top-k
        prog=f"python -m services.{module or service}", description=description, allow_abbrev=False
    )
    add_bus_args(parser)
    parser.add_argument(
        "--id", type=_instance_id, default=None, help="instance id (default: host-pid)"
    )
    parser.add_argument(
        "--config",
        metavar="FILE",
        help="settings from a JSON or TOML file: each key is a flag of this service without its "
        "dashes (`connect = \"tcp/10.0.0.1:7447\"` is --connect tcp/10.0.0.1:7447), tables are "
        "its dotted settings groups (a table `[a.b]` with `c = 1` is --a.b.c 1); flags given on "
        "the command line win",
    )
    return parser


# -- settings: dataclass fields as flags and as keys of a --config file ----------------------
# One mechanism for every service (docs/architecture.md, *Settings*): add_config_args(parser,
# "grasp", GraspConfig) adds --grasp.<field>[.<field>] VALUE for every (nested) field, and
# config_from_flags(args, "grasp", GraspConfig) builds the dataclass from the defaults, the
# --config file and the flags, in that order; a bad value is an error naming the flag or key.

_ORIGIN = "_config_origin"  # args attribute: dest -> "config file F key K" for file values
_FLAG_ORIGIN = "_config_flag_origin"  # args attribute: the same, by flag (--object -> ...)
_TYPED = "_config_typed"  # args attribute: dest -> the option typed (--top-k for selection.top_k)


class _Alias(argparse.Action):
    """Stores like the default action and remembers which option string set the value, so an
    error about it names the flag the user typed."""

    implies: Callable[[Any], dict[str, Any]] | None = None

    def __call__(self, parser, namespace, values, option_string=None) -> None:
        typed = dict(getattr(namespace, _TYPED, None) or {})
        for dest, value in {self.dest: values, **implied(self, values)}.items():
            setattr(namespace, dest, value)
            typed[dest] = option_string
        setattr(namespace, _TYPED, typed)


def implied(action: argparse.Action, value: Any) -> dict[str, Any]:
    """The other settings an alias's value sets ({} for most flags)."""
    implies = getattr(action, "implies", None)
    return implies(value) if implies else {}


def add_config_alias(
    parser,
    flag: str,
    dest: str,
    type: Callable[[Any], Any],
    help: str,
    implies: Callable[[Any], dict[str, Any]] | None = None,
    **kwargs: Any,
) -> None:
    """A short flag for one settings field (--top-k for --selection.top_k): the same dest, so
    the two are one setting; a --config key may use either name (`top_k` or
    `[selection] top_k`), and flags given on the command line win over the file. `implies`
    (value -> {dest: value}) sets more settings with it: a flag kept from before a setting
    became a group (`--selection.suppression_growth 2` is the group's factor 2, and on)."""
    action = parser.add_argument(
        flag, dest=dest, type=type, default=argparse.SUPPRESS, action=_Alias, help=help, **kwargs
    )
    action.implies = implies


def add_config_args(parser: argparse.ArgumentParser, section: str, cls: type) -> None:
    """One flag per leaf field of the dataclass `cls`: --section.field VALUE, nested dataclass
    fields dotted (--grasp.squeeze.steps 4). Booleans read true/false (yes/no, on/off, 1/0),
    tuples comma-separated (`1,2,3.5`; pairs inside them as `8x1,4x2`), optional values
    `none`. Unset flags leave the attribute absent (the file or the default decides)."""
    group = parser.add_argument_group(f"{section} settings ({cls.__name__})")
    for path, hint, default in _leaves(cls, cls()):
        dest = ".".join((section, *path))
        group.add_argument(
            f"--{dest}",
            dest=dest,
            type=setting_converter(hint, f"--{dest}"),
            default=argparse.SUPPRESS,
            action=_Alias,  # the last flag typed for a setting is the one an error names
            metavar=setting_metavar(hint),
            help=f"default {show_value(default)}",
        )


def config_from_flags(args: argparse.Namespace, section: str, cls: type, base: Any = None) -> Any:
    """`cls` (or `base`) with every --section.* flag and config-file key given applied.
    ValueError names the flag (or the file and key) whose value the dataclass refused."""
    origin = getattr(args, _ORIGIN, {}) or {}
    typed = getattr(args, _TYPED, {}) or {}
    given = {
        tuple(dest.split(".")[1:]): value
        for dest, value in vars(args).items()
        if dest.startswith(section + ".")
    }
    start = cls() if base is None else base
    try:
        return _apply(start, given)
    except (ValueError, TypeError) as exc:
        for path, value in given.items():  # which one: the first that fails on its own
            try:
                _apply(start, {path: value})
            except (ValueError, TypeError) as alone:
                dest = ".".join((section, *path))
                where = origin.get(dest) or typed.get(dest) or "--" + dest
                raise ValueError(f"{where} {show_value(value)}: {alone}") from None
        raise ValueError(f"{section} settings: {exc}") from None


def load_config_file(path: str, parser: argparse.ArgumentParser) -> dict[str, Any]:
    """The file's settings as parser defaults {dest: value}, each converted as its flag would
    be; ValueError names the file and the key at fault."""
    import json
    import tomllib
    from pathlib import Path

    try:
        text = Path(path).read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise ValueError(f"config file {path}: not UTF-8 text (JSON or TOML)") from None
    except OSError as exc:
        raise ValueError(f"--config {path}: {exc.strerror or exc}") from None

    def refuse_repeats(pairs: list[tuple[str, Any]]) -> dict:
        seen = [k for i, (k, _) in enumerate(pairs) if k in dict(pairs[:i])]
        if seen:
            raise ValueError(f"config file {path}: key {seen[0]!r} is given twice; give it once")
        return dict(pairs)

    def read_json(text: str) -> Any:
        return json.loads(text, object_pairs_hook=refuse_repeats)

    try:
        if path.endswith(".toml"):
            try:
                data = tomllib.loads(text)
            except tomllib.TOMLDecodeError as exc:
                try:
                    read_json(text)
                except ValueError:
                    raise exc from None
                raise ValueError(
                    f"config file {path}: read as TOML for its name, but it is JSON; name it "
                    f"{Path(path).stem}.json"
                ) from None
        elif path.endswith(".json"):
            data = read_json(text)
        else:
            try:
                data = read_json(text)
            except json.JSONDecodeError:
                data = tomllib.loads(text)
    except (json.JSONDecodeError, tomllib.TOMLDecodeError) as exc:
        hint = ("; a key and a table of one name (`release_on_break = false` beside a "
                "`[selection.release_on_break]` table) set one setting twice: give one"
                if "Cannot overwrite a value" in str(exc) else "")
        raise ValueError(f"config file {path}: not JSON or TOML: {exc}{hint}") from None
    if not isinstance(data, dict):
        raise ValueError(f"config file {path}: expected a map of settings")
    actions = {a.dest: a for a in parser._actions if a.dest not in ("help", "config")}
    by_flag = {  # a key may also be a flag's own name: `top_k` or `top-k` for --top-k
        opt[2:]: a for a in parser._actions for opt in a.option_strings
        if opt.startswith("--") and not opt.startswith("--no-") and a.dest in actions
    }
    out: dict[str, Any] = {}
    origin: dict[str, str] = {}
    for key, value in _flatten(data):
        if key == "config":
            raise ValueError(f"config file {path}: key 'config': a config file cannot name "
                             "another; give one --config on the command line")
        action = actions.get(key) or actions.get(key.replace("-", "_"))
        action = action or by_flag.get(key) or by_flag.get(key.replace("_", "-"))
        if action is None:
            raise ValueError(f"config file {path}: unknown key {key!r} (no --{key} flag here)")
        dest = action.dest
        where = f"config file {path} key {key}"
        if dest in origin:
            raise ValueError(f"{where}: {origin[dest]} sets the same setting; give it once")
        try:
            out[dest] = _file_value(action, value)
        except (ValueError, TypeError, argparse.ArgumentTypeError) as exc:
            raise ValueError(f"{where}: {exc}") from None
        for also, also_value in implied(action, out[dest]).items():
            if also in origin:
                raise ValueError(f"{where}: {origin[also]} sets the same setting; give it once")
            out[also], origin[also] = also_value, where
        given = out[dest] if isinstance(action, argparse._AppendAction) else [out[dest]]
        wrong = [v for v in given if action.choices is not None and v not in action.choices]
        if wrong:
            choices = ", ".join(map(str, action.choices))
            raise ValueError(f"{where}: {wrong[0]!r} is not one of {choices}")
        origin[dest] = where
    out[_ORIGIN] = origin
    return out


@contextmanager
def _not_required(actions: list[argparse.Action]):
    for action in actions:
        action.required = False
    try:
        yield
    finally:
        for action in actions:
            action.required = True


def parse_service_args(
    parser: argparse.ArgumentParser, argv: list[str] | None
) -> argparse.Namespace:
    """Parse the flags over the --config file's settings (the flags win). A required flag
    (the hand bridge's --port) may come from the file instead."""
    required = [a for a in parser._actions if a.required]
    argv = sys.argv[1:] if argv is None else list(argv)
    if sum(a == "--config" or a.startswith("--config=") for a in argv) > 1:
        parser.error("--config is given more than once; give one file")
    with _not_required(required):  # the pre-pass looks only for --config
        pre, _ = parser.parse_known_args(argv)
    if not getattr(pre, "config", None):
        return parser.parse_args(argv)
    try:
        settings = load_config_file(pre.config, parser)
    except ValueError as exc:
        parser.error(str(exc))
    origin = settings.pop(_ORIGIN)
    given: set[str] = set()

    class Typed(argparse.Namespace):
        def __setattr__(self, name: str, value: Any) -> None:
            given.add(name)
            super().__setattr__(name, value)

    # the file's values go in first, so argparse sets only what the command line gave
    typed = Typed(**settings)
    given.clear()
    with _not_required([a for a in required if a.dest in settings]):
        args = argparse.Namespace(**vars(parser.parse_args(argv, namespace=typed)))
    for group in parser._mutually_exclusive_groups:  # as argparse refuses two such flags
        said = []
        for a in group._group_actions:
            if a.dest in settings and a.dest not in given:
                said.append(origin[a.dest])  # the file's value stands
            elif a.dest in given and getattr(args, a.dest) != a.default:  # the command line's
                said.append("/".join(a.option_strings))
        if len(said) > 1:
            parser.error(f"{said[0]} and {said[1]} cannot both be given: choose one")
    # a value the command line gave (even the file's own) is the flag's to answer for
    setattr(args, _ORIGIN, {dest: where for dest, where in origin.items() if dest not in given})
    flags = {a.dest: a.option_strings for a in parser._actions}
    setattr(args, _FLAG_ORIGIN, {
        flag: (where, settings[dest])
        for dest, where in getattr(args, _ORIGIN).items()
        for flag in flags[dest]
    })
    return args


def check_numbers(
    args: argparse.Namespace, positive: Iterable[str] = (), non_negative: Iterable[str] = ()
) -> None:
    """ValueError naming the first flag (by its dest) whose value is not a finite number > 0
    (`positive`) or >= 0 (`non_negative`): a rate of 0 or nan, or a negative period, would
    otherwise stop or spin a service's timers after it started. None (unset) passes."""
    for names, rule in ((positive, "> 0"), (non_negative, ">= 0")):
        for name in names:
            value = getattr(args, name)
            if value is None:
                continue
            ok = math.isfinite(value) and (value > 0 if rule == "> 0" else value >= 0)
            if not ok:
                raise ValueError(
                    f"--{name.replace('_', '-')} must be a finite number {rule}, got {value}"
                )


def as_given(args: argparse.Namespace, message: str) -> str:
    """A check's error about a flag's value (`--object VALUE: why`, `--grip-force must ...`)
    naming the config file's key instead where the value came from that file: a user who
    never typed --object looks in the file for it. Other messages are left as they are."""
    for flag, (where, value) in (getattr(args, _FLAG_ORIGIN, {}) or {}).items():
        rest = message[len(flag) :] if message.startswith(flag) else None
        if rest is not None and rest.startswith((f" {value}:", " must ", ":")):
            return where + rest
    return message


def _flatten(data: dict, prefix: str = "") -> list[tuple[str, Any]]:
    out = []
    for key, value in data.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            out += _flatten(value, name + ".")
        else:
            out.append((name, value))
    return out


def _file_value(action: argparse.Action, value: Any) -> Any:
    if action.nargs == 0:  # store_true / store_false / --x and --no-x
        if not isinstance(value, bool):
            raise ValueError(f"expected true or false, got {value!r}")
        if isinstance(action, argparse.BooleanOptionalAction):
            return value
        return value if action.const is True else not value
    if isinstance(action, argparse._AppendAction):  # a repeatable flag: a list, or one value
        values = value if isinstance(value, list) else [value]
        return [_one_value(action, v) for v in values]
    return _one_value(action, value)


def _one_value(action: argparse.Action, value: Any) -> Any:
    convert = action.type
    if convert is None:
        return value if isinstance(value, str) else str(value)
    if getattr(convert, "native", False) or isinstance(value, str):
        return convert(value)
    if isinstance(value, bool):
        raise ValueError(f"expected {setting_metavar(convert)}, got {value!r}")
    text = ",".join(map(str, value)) if isinstance(value, list) else str(value)
    return convert(text)


def _leaves(cls: type, obj: Any, path: tuple = ()) -> list[tuple[tuple, Any, Any]]:
    import dataclasses
    import typing

    hints = typing.get_type_hints(cls)
    out = []
    for f in dataclasses.fields(cls):
        value = getattr(obj, f.name)
        if dataclasses.is_dataclass(value):
            out += _leaves(type(value), value, path + (f.name,))
        else:
            out.append((path + (f.name,), hints[f.name], value))
    return out


def _apply(obj: Any, given: dict[tuple, Any]) -> Any:
    import dataclasses

    tree: dict[str, Any] = {}
    for path, value in given.items():
        node = tree
        for part in path[:-1]:
            node = node.setdefault(part, {})
        node[path[-1]] = value

    def build(o: Any, changes: dict[str, Any]) -> Any:
        fields = {}
        for name, value in changes.items():
            fields[name] = build(getattr(o, name), value) if isinstance(value, dict) else value
        return dataclasses.replace(o, **fields)

    return build(obj, tree)


def show_value(value: Any) -> str:
    """A setting's value as its flag takes it (true, none, 8x1,4x2)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if value is None:
        return "none"
    if isinstance(value, tuple):
        return ",".join("x".join(map(str, v)) if isinstance(v, tuple) else str(v) for v in value)
    return str(value)


def setting_metavar(hint: Any) -> str:
    import collections.abc
    import types
    import typing

    if hint is bool:
        return "true|false"
    if hint is int:
        return "INT"
    if hint is float:
        return "X"
    args = typing.get_args(hint)
    if isinstance(hint, types.UnionType) or typing.get_origin(hint) is typing.Union:
        inner = [a for a in args if a is not type(None)]
        shown = "|".join(dict.fromkeys(setting_metavar(a) for a in inner))
        return f"{shown}|none" if len(inner) < len(args) else shown
    if typing.get_origin(hint) in (tuple, collections.abc.Sequence):
        return "A,B,..."
    return "VALUE"


def setting_converter(hint: Any, name: str) -> Callable[[Any], Any]:
    """A function that reads one value of type `hint` from flag text or from a file's native
    value (bool, number, list), raising argparse.ArgumentTypeError naming what it expected."""
    import collections.abc
    import types
    import typing

    bad = argparse.ArgumentTypeError
    origin, args = typing.get_origin(hint), typing.get_args(hint)

    def conv(value: Any) -> Any:
        if hint is bool:
            if isinstance(value, bool):
                return value
            text = str(value).strip().lower()
            if text in ("true", "yes", "on", "1"):
                return True
            if text in ("false", "no", "off", "0"):
                return False
            raise bad(f"expected true or false, got {value!r}")
        if hint is int:
            if isinstance(value, int) and not isinstance(value, bool):
                return value
            try:
                return int(str(value).strip())
            except ValueError:
                raise bad(f"expected a whole number, got {value!r}") from None
        if hint is float:
            if isinstance(value, (int, float)) and not isinstance(value, bool):
                return float(value)
            try:
                return float(str(value).strip())
            except ValueError:
                raise bad(f"expected a number, got {value!r}") from None
        if isinstance(hint, types.UnionType) or origin is typing.Union:
            inner = [a for a in args if a is not type(None)]
            if len(inner) < len(args) and (
                value is None or str(value).strip().lower() in ("none", "null")
            ):
                return None
            first = None
            for kind in inner:  # `float | Sequence[float]`: one value, else one per finger
                try:
                    return setting_converter(kind, name)(value)
                except argparse.ArgumentTypeError as exc:
                    first = first or exc
            raise first
        if origin is collections.abc.Sequence:  # as tuple[X, ...]
            return setting_converter(tuple[args[0], ...], name)(value)
        if origin is tuple:
            if isinstance(value, str):
                text = value.strip()
                items: list = [] if text.lower() in ("", "none", "off") else text.split(",")
                if args and typing.get_origin(args[0]) is tuple:
                    items = [p.lower().split("x") for p in items]
            elif isinstance(value, (list, tuple)):
                items = list(value)
            else:
                raise bad(f"expected a list, got {value!r}")
            if len(args) == 2 and args[1] is Ellipsis:
                kinds = [args[0]] * len(items)
            else:
                if len(items) != len(args):
                    raise bad(f"expected {len(args)} values, got {len(items)}")
                kinds = list(args)
            return tuple(setting_converter(k, name)(v) for k, v in zip(kinds, items))
        return value

    conv.native = True  # type: ignore[attr-defined]  # reads file values as they are
    conv.__name__ = setting_metavar(hint)
    return conv


class Service:
    """Session, token, queue and stop handling shared by the six services."""

    def __init__(self, name: str, bus: BusConfig, instance: str | None = None):
        self.name = name
        self.bus = bus
        self.keys = bus.keys
        self.instance = instance or f"{os.uname().nodename}-{os.getpid()}"
        self.stop_event = threading.Event()
        self.work: queue.Queue = queue.Queue(maxsize=QUEUE_SIZE)
        self._handling = threading.Lock()  # held while any handler, timer or call runs
        self._pending = 0  # items queued and not yet handled
        self._pending_lock = threading.Lock()
        self._stopping = False  # stop_event as a plain flag, for the per-message path
        self._signalled: float | None = None  # when the first SIGINT/SIGTERM came
        self.session: zenoh.Session | None = None
        self._declared: list[Any] = []
        self._publishers: list[Any] = []
        self._timers: list[tuple[float, Callable[[], None]]] = []
        self.rejected = 0
        self.outboxes: dict[str, Outbox] = {}

    # declarations ---------------------------------------------------------------
    def subscribe(
        self,
        key: str,
        schema: str,
        handler: Callable[..., None],
        inline: bool = True,
        keyed: bool = False,
    ) -> None:
        """Messages on `key` of `schema`, validated, to handler(message). `inline=False`
        always hands them to the worker, even when idle: a handler that runs for seconds
        then leaves the subscription's callback thread free to queue what comes next, so
        that the handler can see it waiting (`queued`). `keyed`: handler(message, key), for a
        handler that checks the message against the key it came on (who sent it)."""
        acquire, release, parse = self._handling.acquire, self._handling.release, schemas.parse

        def on_sample(sample: zenoh.Sample) -> None:
            payload = sample.payload.to_bytes()
            to = handler
            if keyed:
                came_on = str(sample.key_expr)

                def to(msg: dict) -> None:
                    handler(msg, came_on)

            if not inline:
                if not self._stopping:
                    self._enqueue(("msg", schema, to, str(sample.key_expr), payload))
                return
            # _deliver written out for messages, the kind that comes by the thousand
            if not self._pending and acquire(False):
                try:
                    if not self._pending and not self._stopping:
                        try:
                            to(parse(payload, schema))
                        except Exception as exc:
                            self._failed(exc, sample.key_expr)
                        return
                finally:
                    release()
            self._deliver(("msg", schema, to, str(sample.key_expr), payload))

        self._declared.append(self.session.declare_subscriber(key, on_sample))

    def queryable(
        self,
        key: str,
        schema: str | Callable[[zenoh.Query], None] | None = None,
        handler: Callable[[Any], dict | Reply] | None = None,
    ) -> None:
        """Queries on `key`, parsed as `subscribe` parses messages, one handler at a time.

        * `queryable(key, schema, handler)`: the query's payload is decoded and validated as
          `schema`; handler(message) returns the reply message (sent as msgpack).
        * `queryable(key, handler=handler)`: a query that carries its request in the
          selector (`memory/match?angles=...`): handler(QueryRequest(key, params)) returns the
          reply message or a `Reply` of a format of its own.
        A query without the payload its schema needs, a payload that fails it, or a handler
        that raises gets an error reply naming the field (and the reason on the errors key);
        it never takes the service down and never leaves the caller waiting for its timeout.
        `queryable(key, fn)`, fn(query) replying itself, is the bare form (coda.bench_peer
        measures the bus with it).
        """
        if handler is None and callable(schema):
            raw = schema
        else:
            raw = self._query_handler(schema, handler)

        def on_query(query: zenoh.Query) -> None:
            self._deliver(("query", None, raw, str(query.key_expr), query))

        self._declared.append(self.session.declare_queryable(key, on_query, complete=False))

    def _query_handler(
        self, schema: str | None, handler: Callable[[Any], dict | Reply]
    ) -> Callable[[zenoh.Query], None]:
        def answer(query: zenoh.Query) -> None:
            self.answer(query, schema, handler)

        return answer

    def answer(self, query: Any, schema: str | None, handler: Callable[[Any], dict | Reply]):
        """Parse one query, run its handler, send the reply (or the error reply). `query` needs
        only zenoh.Query's key_expr, selector, parameters, payload, reply and reply_err, so
        tests drive it with a stand-in."""
        try:
            if schema is None:
                request: Any = QueryRequest(str(query.key_expr), query_params(query.parameters))
            else:
                if query.payload is None:
                    raise schemas.MessageError(f"{schema}: the query carries no payload")
                request = schemas.parse(query.payload.to_bytes(), schema)
            result = handler(request)
        except schemas.MessageError as exc:
            self.reply_error(query, str(exc), exc.refused)
            return
        except Exception as exc:
            log.exception("query handler failed")
            self.reply_error(query, f"{type(exc).__name__}: {exc}")
            return
        if isinstance(result, Reply):
            if result.error is not None:
                self.reject(result.error, str(query.selector))
                query.reply_err(result.payload, encoding=result.encoding)
            else:
                query.reply(result.key or query.key_expr, result.payload, encoding=result.encoding)
        elif result is None:
            self.reply_error(query, f"{schema or str(query.key_expr)}: no reply")
        else:
            self.reply(query, result)

    def watch_alive(self, service: str, on_change: Callable[[str, bool], None]) -> None:
        """on_change(instance, alive) on the worker thread as tokens of `service` come and go."""

        def on_sample(sample: zenoh.Sample) -> None:
            inst = self.keys.alive_instance(str(sample.key_expr))[1]
            alive = sample.kind == zenoh.SampleKind.PUT
            self.call_soon(lambda: on_change(inst, alive))

        self._declared.append(
            self.session.liveliness().declare_subscriber(
                self.keys.alive_all(service), on_sample, history=True
            )
        )

    def hand_over(
        self, consumer: str, settled_by: Iterable[str]
    ) -> Callable[[str, str, dict], None]:
        """send(antigen_id, key, message): publish, and keep it (shared.outbox) until a
        message on one of the `settled_by` keys (each ending in the antigen id) shows the
        next stage took it over; what is kept is sent again whenever an instance of
        `consumer` comes (back) and when this service gets its router back."""
        box = self.outboxes[consumer] = Outbox()

        def on_settle(sample: zenoh.Sample) -> None:
            box.settle(self.keys.last_chunk(str(sample.key_expr)))

        for key in settled_by:
            self._declared.append(self.session.declare_subscriber(key, on_settle))

        def resend(why: str) -> None:
            for antigen_id, key, message in box.due():
                log.info("antigen %s: sending %s again (%s)", antigen_id, key, why)
                self.publish(key, message)

        self.watch_alive(consumer, lambda inst, alive: alive and resend(f"{consumer} {inst} up"))
        had_router = [True]

        def check_router() -> None:
            now = self._has_router()
            if now and not had_router[0]:
                resend("router back")
            had_router[0] = now

        if self.bus.mode == "client":
            self.every(0.5, check_router)

        def send(antigen_id: str, key: str, message: dict) -> None:
            box.keep(antigen_id, key, message)  # before the put: a fast settle is not missed
            self.publish(key, message)

        return send

    def call_soon(self, fn: Callable[[], None]) -> None:
        """Run fn on the worker thread, after the work already queued."""
        self._enqueue(("call", None, fn, "", None))

    def queued(self, schema: str) -> list[dict]:
        """The messages of `schema` waiting in the work queue behind the running handler,
        decoded (one that does not parse is left out: it is rejected when its turn comes).
        A long handler asks this to give way to what came after it (the evaluator sets a
        maturation aside for a primary response)."""
        with self.work.mutex:
            payloads = [it[4] for it in self.work.queue if it[0] == "msg" and it[1] == schema]
        waiting = []
        for payload in payloads:
            try:
                waiting.append(schemas.parse(payload, schema))
            except schemas.MessageError:
                pass
        return waiting

    def every(self, period_s: float, fn: Callable[[], None]) -> None:
        """Run fn on the worker thread every period_s seconds (never concurrently with handlers)."""
        self._timers.append((period_s, fn))

    # sending -------------------------------------------------------------------
    def publish(self, key: str, message: dict, block: bool = True, hold: bool = True) -> None:
        """Put one message. With `hold`, a client that has lost its router waits for it to
        come back (up to ROUTER_WAIT_S) first: Zenoh buffers nothing while the router is
        down, so a repertoire or an outcome put then would be lost with its demonstration."""
        if hold and self.bus.mode == "client" and not self._has_router():
            self._wait_router(key)
        cc = zenoh.CongestionControl.BLOCK if block else zenoh.CongestionControl.DROP
        self.session.put(key, codec.encode(message), congestion_control=cc, encoding=MSGPACK)

    def _has_router(self) -> bool:
        try:
            return bool(self.session.info.routers_zid())
        except Exception:  # a closed session: the put that follows says so
            return True

    def _wait_router(self, key: str) -> None:
        log.warning("no router connected; holding %s until one is (up to %g s)", key, ROUTER_WAIT_S)
        deadline = time.monotonic() + ROUTER_WAIT_S
        while time.monotonic() < deadline and not self._stopping:
            time.sleep(0.05)
            if self._has_router():
                log.info("router back; sending %s", key)
                return
        log.error("no router for %g s; sending %s anyway (it may be lost)", ROUTER_WAIT_S, key)

    def publisher(self, key: str, block: bool = True) -> Callable[[dict], None]:
        """send(message) for one key published over and over (a hand's states): a declared
        publisher, so the key is resolved once rather than with every message."""
        cc = zenoh.CongestionControl.BLOCK if block else zenoh.CongestionControl.DROP
        pub = self.session.declare_publisher(key, congestion_control=cc, encoding=MSGPACK)
        self._declared.append(pub)
        self._publishers.append(pub)
        return lambda message: pub.put(codec.encode(message))

    def reject(self, reason: str, key: str = "") -> None:
        self.rejected += 1
        # clipped: a selector of any length can come from any client, and must not flood the log
        key, reason = _clip(key, 200), _clip(reason, 1000)
        log.warning("rejected message on %s: %s", key or "?", reason)
        try:
            msg = schemas.error_report(self.name, reason, key)
            # blocking: under a burst of bad input Zenoh's default (drop) loses reports
            self.publish(self.keys.errors(self.name), msg, block=True, hold=False)
        except Exception:  # the report itself must never take the service down
            log.exception("could not publish rejection")

    def reply(self, query: zenoh.Query, message: dict) -> None:
        query.reply(query.key_expr, codec.encode(message), encoding=MSGPACK)

    def reply_error(self, query: zenoh.Query, reason: str, refused: str | None = None) -> None:
        self.reject(reason, str(query.key_expr))
        report = schemas.error_report(self.name, reason, str(query.key_expr), refused)
        query.reply_err(codec.encode(report), encoding=MSGPACK)

    # running -------------------------------------------------------------------
    def _deliver(self, item: tuple) -> None:
        """Handle on this callback thread when the service is idle, else queue. Only an empty
        queue lets a message through at once, so none overtakes one that came before it."""
        if self._stopping:
            return
        if self._handling.acquire(blocking=False):
            try:
                if self._pending == 0:
                    self._handle(item)
                    return
            finally:
                self._handling.release()
        self._enqueue(item)

    def _enqueue(self, item: tuple) -> None:
        """Queue for the worker. A full queue holds the callback thread back for up to
        QUEUE_WAIT_S (a burst is slowed, not lost); only a worker stuck that long makes it
        drop, and say so."""
        with self._pending_lock:
            self._pending += 1
        try:
            self.work.put(item, timeout=QUEUE_WAIT_S)
        except queue.Full:
            with self._pending_lock:
                self._pending -= 1
            self.reject(
                f"work queue full ({QUEUE_SIZE}) for {QUEUE_WAIT_S} s; message dropped", item[3]
            )

    def _message(self, schema: str, handler: Callable, payload: bytes, key: str) -> None:
        try:
            handler(schemas.parse(payload, schema))
        except Exception as exc:
            self._failed(exc, key)

    def _failed(self, exc: Exception, key: Any) -> None:
        """A bad message, or one its handler found bad or failed on, rejected naming its key
        (made text only now: on the fast path `key` is Zenoh's KeyExpr)."""
        if isinstance(exc, schemas.MessageError):
            self.reject(str(exc), str(key))
        else:
            log.exception("handler failed")
            self.reject(f"{type(exc).__name__}: {exc}", str(key))

    def _handle(self, item: tuple) -> None:
        kind, schema, handler, key, payload = item
        if kind == "msg":
            self._message(schema, handler, payload, key)
        elif kind == "call":
            self._safe(handler)
        elif kind == "query":
            self._safe(handler, payload)
            payload.drop()

    def _safe(self, fn: Callable, *args: Any) -> None:
        try:
            fn(*args)
        except Exception as exc:
            self._failed(exc, "")

    def _worker(self) -> None:
        due = [time.monotonic() + period for period, _ in self._timers]
        while not self.stop_event.is_set():
            timeout = 0.1
            if due:
                timeout = max(0.0, min(0.1, min(due) - time.monotonic()))
            try:
                item = self.work.get(timeout=timeout)
            except queue.Empty:
                pass
            else:
                with self._handling:
                    try:
                        self._handle(item)
                    finally:  # or every later message would wait for the queue
                        with self._pending_lock:
                            self._pending -= 1
            now = time.monotonic()
            for i, (period, fn) in enumerate(self._timers):
                if now >= due[i]:
                    due[i] = now + period
                    with self._handling:
                        self._safe(fn)

    def run(
        self, setup: Callable[[Service], None], teardown: Callable[[], None] | None = None
    ) -> int:
        """Open the session, call setup(self) to declare, then serve until SIGINT/SIGTERM."""
        signal.signal(signal.SIGINT, self._on_signal)
        signal.signal(signal.SIGTERM, self._on_signal)
        try:
            self.session = open_session(self.bus)
        except BusError as exc:
            log.error("%s", exc)
            return 3
        try:
            setup(self)
            worker = threading.Thread(target=self._worker, name=f"{self.name}-worker", daemon=True)
            worker.start()
            token = self.session.liveliness().declare_token(
                self.keys.alive(self.name, self.instance)
            )
            log.info(
                "ready as %s on %s (prefix %s)",  # the log line already names the service
                self.instance,
                ",".join(self.bus.connect or self.bus.listen),
                self.bus.prefix,
            )
            while not (self._stopping or self.stop_event.is_set()):
                time.sleep(0.2)  # polled: a signal handler only sets a flag (see _on_signal)
            self.stop()
            log.info("stopping")
            # the token and what receives go first (others see this instance leave and take
            # its work over); publishers only once the worker and any running handler are
            # done, so that no timer or handler puts through an undeclared publisher
            token.undeclare()
            sending = {id(p) for p in self._publishers}
            _undeclare(d for d in reversed(self._declared) if id(d) not in sending)
            worker.join(timeout=2.0)
            idle = not worker.is_alive() and self._handling.acquire(timeout=2.0)
            _undeclare(self._publishers)
            if not idle:
                log.warning("a handler is still running; exiting without teardown")
            elif teardown:
                teardown()
        finally:
            try:
                self.session.close()
            except Exception:
                pass
        return 0

    def _on_signal(self, signum: int, frame: Any) -> None:
        """Plain flags only: Event.set() here can deadlock the main thread inside its own
        Event.wait(). A second signal forces exit, unless it comes within a second of the
        first (the kernel sends a parent-death signal once per exiting thread of coda up)."""
        now = time.monotonic()
        if self._signalled is not None and now - self._signalled > 1.0:
            os._exit(1)
        if self._signalled is None:
            self._signalled = now
        self._stopping = True

    def stop(self) -> None:
        """Stop handling: nothing that arrives from now on is handled; run() then returns."""
        self._stopping = True
        self.stop_event.set()


def _undeclare(declarations) -> None:
    for decl in declarations:
        try:
            decl.undeclare()
        except Exception:  # already gone with its session: nothing left to release
            pass


def run_service(
    name: str,
    description: str,
    build: Callable[[argparse.Namespace, Service], Callable[[], None] | None],
    add_args: Callable[[argparse.ArgumentParser], None] | None = None,
    argv: list[str] | None = None,
    check: Callable[[argparse.Namespace], Any] | None = None,
    module: str | None = None,
) -> int:
    """The main() of every service: parse flags, set up logging, run until stopped.
    `check(args)` raising ValueError rejects the flags before anything starts."""
    parser = service_parser(name, description, module)
    if add_args:
        add_args(parser)
    args = parse_service_args(parser, argv)
    if check:
        try:
            check(args)
        except ValueError as exc:
            parser.error(as_given(args, str(exc)))
    setup_logging(name)
    sys.setswitchinterval(SWITCH_INTERVAL_S)
    try:
        bus = config_from_args(args)
    except ValueError as exc:
        parser.error(str(exc))
    service = Service(name, bus, args.id or f"{name}-{uuid.uuid4().hex[:6]}")
    teardown: list[Callable[[], None] | None] = []
    code = service.run(
        lambda s: teardown.append(build(args, s)), lambda: [fn() for fn in teardown if fn]
    )
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)
