"""What a stage has handed on and keeps until the next stage shows it took it over.

Zenoh buffers nothing: a message put while its consumer restarts, or while the router is
down, is gone, and with it the demonstration. So each stage keeps what it sent (by antigen
id) until a message of the next stage about the same antigen appears, and sends it all again
whenever an instance of its consumer comes (back). Consumers drop repeats of work they
already did (`Recent`), so a resend costs nothing where nothing was lost.
No bus code here: the runner wires it (Service.hand_over).
"""

from __future__ import annotations

import threading
import time
from collections import OrderedDict
from typing import Any

MAX_AGE_S = 600.0
MAX_ITEMS = 1000


class Outbox:
    """(key, message) per antigen id, oldest first; bounded in age and number."""

    def __init__(self, max_age_s: float = MAX_AGE_S, max_items: int = MAX_ITEMS) -> None:
        self.max_age_s = max_age_s
        self.max_items = max_items
        self._items: OrderedDict[str, tuple[float, str, Any]] = OrderedDict()
        self._lock = threading.Lock()  # kept from the worker, settled from Zenoh's threads

    def keep(self, antigen_id: str, key: str, message: Any, now: float | None = None) -> None:
        now = time.monotonic() if now is None else now
        with self._lock:
            self._items.pop(antigen_id, None)
            self._items[antigen_id] = (now, key, message)
            while len(self._items) > self.max_items:
                self._items.popitem(last=False)

    def settle(self, antigen_id: str) -> bool:
        """The next stage took this antigen over: forget it. True if it was kept."""
        with self._lock:
            return self._items.pop(antigen_id, None) is not None

    def due(self, now: float | None = None) -> list[tuple[str, str, Any]]:
        """(antigen id, key, message) of everything still kept, oldest first; what is older
        than max_age_s is dropped (its demonstration's teach has long given up)."""
        now = time.monotonic() if now is None else now
        with self._lock:
            old = [a for a, (t, _, _) in self._items.items() if now - t > self.max_age_s]
            for antigen_id in old:
                del self._items[antigen_id]
            return [(a, key, msg) for a, (_, key, msg) in self._items.items()]

    def __len__(self) -> int:
        with self._lock:
            return len(self._items)

    def __contains__(self, antigen_id: str) -> bool:
        with self._lock:
            return antigen_id in self._items


class Recent:
    """The last `size` antigen ids a stage handled, to drop a resent repeat."""

    def __init__(self, size: int = 4096) -> None:
        self.size = size
        self._ids: OrderedDict[str, None] = OrderedDict()
        self._lock = threading.Lock()

    def add(self, antigen_id: str) -> None:
        with self._lock:
            self._ids[antigen_id] = None
            self._ids.move_to_end(antigen_id)
            while len(self._ids) > self.size:
                self._ids.popitem(last=False)

    def __contains__(self, antigen_id: str) -> bool:
        with self._lock:
            return antigen_id in self._ids
