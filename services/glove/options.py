"""One option surface for reading a demonstration: the same flags on `coda glove extract`,
`coda teach` and `coda bench grasp --demo`, one conversion from flags to the reader's
settings, and errors that name the flags (`services.glove.recording.FLAGS`)."""

from __future__ import annotations

import argparse
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from services.glove.recording import (
    CHOICES,
    FLAGS,
    GLOVES,
    ColumnMapping,
    Extraction,
    RecordingError,
    StableWindowConfig,
    extract,
)

_DEFAULTS = StableWindowConfig()
# flag -> (config field, type, metavar, help)
_WINDOW_FLAGS = (
    ("angle_threshold_deg", float, "DEG", "max std of each angle in a window, drift removed"),
    ("force_threshold_n", float, "N", "max std of each force in a window, drift removed"),
    ("min_duration_s", float, "S", "how long the hold must stay stable"),
    (
        "grip_force_n",
        float,
        "N",
        "force rise above the rest baseline that counts as contact; 0 for a glove "
        "without force sensors",
    ),
    (
        "light_grip_n",
        float,
        "N",
        "where nothing rises by --grip-force, a rise this large over the force read as the "
        "hand left rest is a light grasp; 0: off",
    ),
    ("rest_s", float, "S", "the start of the recording that is the rest baseline; 0: none"),
    ("leave_deg", float, "DEG", "flex this far from the rest posture has left it"),
    ("max_drift_deg_s", float, "DEG/S", "a hold drifts slower than this; a reach is faster"),
    ("max_bad_share", float, "SHARE", "glitch frames allowed, of all frames and of the hold"),
)


def _dest(name: str, flat: bool) -> str:
    return FLAGS[name].lstrip("-").replace("-", "_") if flat else f"window_{name}"


def add_window_options(
    parser: argparse.ArgumentParser, *, calibration: bool = True, flat: bool = False
) -> None:
    """Add --glove, --mapping, --calibration and every hold option (not --object: the commands
    already have their own). `calibration=False` leaves --calibration to a parser that has
    its own (the glove service's serves the serial glove too). `flat`: each flag's value is
    stored under its own name (`grip_force`), so that a service's --config file takes
    `grip-force = 0` as it takes its other flags."""
    group = parser.add_argument_group("reading the demonstration")
    group.add_argument(
        "--glove",
        choices=GLOVES,
        default="auto",
        help="file layout: this project's CSV/JSONL (coda), a VMG30 text export (vmg30), "
        "or recognised by its shape (auto, the default)",
    )
    group.add_argument(
        "--mapping", metavar="MAP.json", help="column mapping for another glove's CSV/JSONL"
    )
    if calibration:
        group.add_argument(
            "--calibration",
            metavar="FILE",
            help="VMG30 scaling (JSON or TOML, docs/glove.md) instead of the default",
        )
    for name, kind, metavar, text in _WINDOW_FLAGS:
        group.add_argument(
            FLAGS[name],
            dest=_dest(name, flat),
            type=kind,
            default=getattr(_DEFAULTS, name),
            metavar=metavar,
            help=f"{text} (default %(default)g)",
        )
    group.add_argument(
        "--choose",
        dest=_dest("choose", flat),
        choices=CHOICES,
        default=_DEFAULTS.choose,
        help="of several stable stretches in contact, which is the hold (default %(default)s)",
    )
    parser.set_defaults(window_flat=flat)


def window_config(args: argparse.Namespace) -> StableWindowConfig:
    """The hold rule the flags ask for; ValueError naming the flag for a bad value."""
    flat = getattr(args, "window_flat", False)
    values = {name: getattr(args, _dest(name, flat)) for name, *_ in _WINDOW_FLAGS}
    return StableWindowConfig(**values, choose=getattr(args, _dest("choose", flat)))


@dataclass(frozen=True)
class ReadOptions:
    """How to read a demonstration file: layout, mapping, calibration and hold rule."""

    config: StableWindowConfig = _DEFAULTS
    glove: str = "auto"
    mapping: ColumnMapping | None = None
    calibration: Any = None

    def extract(self, path: str | Path, object: str | None = None, warn=None) -> Extraction:
        return extract(
            path,
            self.config,
            self.mapping,
            glove=self.glove,
            calibration=self.calibration,
            object=object,
            warn=warn,
        )


def read_options(args: argparse.Namespace) -> ReadOptions:
    """The ReadOptions of the flags `add_window_options` added.

    Raises ValueError (a bad value, naming its flag) or RecordingError (a mapping or
    calibration file that cannot be read, naming the file)."""
    from services.glove.vmg30 import Vmg30Calibration

    config = window_config(args)
    mapping = ColumnMapping.load(args.mapping) if args.mapping else None
    calibration = Vmg30Calibration.load(args.calibration) if args.calibration else None
    if calibration is not None and args.glove == "coda":
        raise RecordingError(args.calibration, "--calibration is for --glove vmg30")
    return ReadOptions(config, args.glove, mapping, calibration)


def object_flag(flag: str, text: str) -> str:
    """The canonical spec of an object given on the command line; ValueError naming the flag."""
    from shared.objects import ObjectSpecError, parse_object_spec

    try:
        return str(parse_object_spec(text))
    except ObjectSpecError as exc:
        raise ValueError(f"{flag} {text}: {exc}") from None


def read_demo(args: argparse.Namespace, path: str | Path, warn=None) -> Extraction:
    """A demonstration file as every reader of one takes it (`coda teach`, `coda glove
    replay`, the glove service's --file): the reading flags, glitch frames passed to `warn`,
    and the object (--object, else the file's) required, its canonical spec in `.object`.

    One function so that they all refuse the same files. Raises RecordingError or
    ValueError, naming the file or the flag."""
    if args.object:  # it replaces the file's, which is then not checked
        ex = read_options(args).extract(path, object=args.object, warn=warn)
        return replace(ex, object=object_flag("--object", args.object))
    ex = read_options(args).extract(path, warn=warn)  # checks the object the file names
    if not ex.object:
        raise ValueError(f"{path} names no object; pass --object SPEC")
    return replace(ex, object=object_flag("the object of " + str(path), ex.object))
