"""Every Zenoh key the system uses, built here and nowhere else.

Two planes below the prefix, mirroring the chapter's Arduino-Pi split (section 6):
- device plane: what a glove publishes (`antigen/`, `glove/`) and what a hand serves
  (`hand/<id>/cmd|state|trial|scene`); a serial bridge to real hardware serves the same keys.
- processing plane: `antibodies/`, `repertoire/`, `recall/`, `outcome/`, `stored/`, `memory/`.
Plus `alive/<service>/<id>` (liveliness), `errors/<service>` and `supervisor/status`.
Ids are percent-encoded so that one id is always one key chunk (no `/`, `*`, `$`, `?`, `#`).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from urllib.parse import quote, unquote

DEFAULT_PREFIX = "coda"
_PREFIX_RE = re.compile(r"^[A-Za-z0-9_.\-]+(/[A-Za-z0-9_.\-]+)*$")
SERVICES = ("glove", "memory", "cloner", "evaluator", "trainer", "hand")


ANY = "*"


def chunk(ident: str) -> str:
    """Encode an id so that it is exactly one key chunk; ANY stays the one-chunk wildcard."""
    if not ident:
        raise ValueError("an id used in a key must not be empty")
    if ident == ANY:
        return ANY
    return quote(str(ident), safe="-_.")


def unchunk(text: str) -> str:
    return unquote(text)


@dataclass(frozen=True)
class Keys:
    prefix: str = DEFAULT_PREFIX

    def __post_init__(self) -> None:
        if not _PREFIX_RE.match(self.prefix):
            raise ValueError(
                f"key prefix {self.prefix!r} must be chunks of letters, digits, '_', '-', '.' "
                "separated by '/'"
            )

    def _k(self, *parts: str) -> str:
        return "/".join((self.prefix, *parts))

    # device plane
    def antigen(self, glove: str, seq: int) -> str:
        return self._k("antigen", chunk(glove), str(int(seq)))

    def antigens(self) -> str:
        return self._k("antigen", "**")

    def glove_demo(self, glove: str) -> str:
        """Queryable where a glove source accepts a demonstration to publish (coda teach)."""
        return self._k("glove", chunk(glove), "demo")

    def glove_demos(self) -> str:
        return self._k("glove", "*", "demo")

    def hand_cmd(self, hand: str) -> str:
        return self._k("hand", chunk(hand), "cmd")

    def hand_state(self, hand: str) -> str:
        return self._k("hand", chunk(hand), "state")

    def hand_trial(self, hand: str) -> str:
        return self._k("hand", chunk(hand), "trial")

    def hand_scene(self, hand: str) -> str:
        return self._k("hand", chunk(hand), "scene")

    # processing plane
    def antibodies(self, antigen_id: str) -> str:
        return self._k("antibodies", chunk(antigen_id))

    def repertoire(self, antigen_id: str) -> str:
        return self._k("repertoire", chunk(antigen_id))

    def recall(self, antigen_id: str) -> str:
        return self._k("recall", chunk(antigen_id))

    def outcome(self, antigen_id: str) -> str:
        return self._k("outcome", chunk(antigen_id))

    def stored(self, antigen_id: str) -> str:
        """Where memory acknowledges an outcome: stored durably, or why not (coda teach)."""
        return self._k("stored", chunk(antigen_id))

    def supervisor(self) -> str:
        """Queryable of `coda up`: its children, their restarts and exit codes."""
        return self._k("supervisor", "status")

    def memory(self, *path: str) -> str:
        return self._k("memory", *path)

    def memory_path(self, key: str) -> str:
        """The part of a `<p>/memory/...` key after `memory/`."""
        head = self._k("memory") + "/"
        return key[len(head) :] if key.startswith(head) else ""

    # control
    def alive(self, service: str, instance: str) -> str:
        return self._k("alive", chunk(service), chunk(instance))

    def alive_all(self, service: str | None = None) -> str:
        return self._k("alive", chunk(service), "*") if service else self._k("alive", "**")

    def errors(self, service: str) -> str:
        return self._k("errors", chunk(service))

    def errors_all(self) -> str:
        return self._k("errors", "*")

    def last_chunk(self, key: str) -> str:
        return unchunk(key.rsplit("/", 1)[-1])

    def alive_instance(self, key: str) -> tuple[str, str]:
        """(service, instance) from an `alive/<service>/<id>` key."""
        parts = key.split("/")
        return unchunk(parts[-2]), unchunk(parts[-1])
