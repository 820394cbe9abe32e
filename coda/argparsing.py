"""The `coda` command's argument parser: negative numbers are values, never options.

argparse takes `--posture -10,20,30,40,50` for an option named `-10,...` and answers
"expected one argument"; here any token that starts with `-` and a digit (or `-.` and a digit)
is a value, so the command can say what is wrong with the number itself.
"""

from __future__ import annotations

import argparse
import math
import re

NEGATIVE_VALUE = re.compile(r"^-\.?\d")
EXIT_BAD_INPUT = 2  # what every coda command exits with on input it refuses, as argparse does


class CodaParser(argparse.ArgumentParser):
    """ArgumentParser whose subparsers are CodaParsers too (add_subparsers uses the type)."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        # argparse (3.11) reads this to tell a negative number from an option
        self._negative_number_matcher = NEGATIVE_VALUE


def seconds(text: str) -> float:
    """An argparse type for a wait in seconds: a finite number above zero."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected seconds, got {text!r}") from None
    if not math.isfinite(value) or value <= 0:
        raise argparse.ArgumentTypeError(f"must be a number of seconds above 0, got {text}")
    return value


def spec_text(text: str) -> str:
    """An argparse type for an object given on the command line: not empty (an empty one
    would quietly mean "the file's object")."""
    if not text.strip():
        raise argparse.ArgumentTypeError("an empty object spec; give NAME or SPEC, or leave it out")
    return text


def count(low: int):
    """An argparse type for a number of processes: a whole number of at least `low`."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
        if value < low:
            raise argparse.ArgumentTypeError(f"must be {low} or more, got {value}")
        return value

    return parse
