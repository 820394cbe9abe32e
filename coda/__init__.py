"""CODA: the command line, the supervisor, the benchmarks and reports.

`import coda` registers the Gymnasium environment `coda/HandGrasp-v0` (services/hand/env.py)
without importing Gymnasium itself, so the command line stays quick to start: when Gymnasium
is already imported it registers at once, otherwise the moment Gymnasium is. So both
`import coda, gymnasium as gym; gym.make("coda/HandGrasp-v0")` and
`gym.make("coda:coda/HandGrasp-v0")` (Gymnasium imports the module before the `:`) work.
"""

from __future__ import annotations

import importlib.abc
import sys

ENV_ID = "coda/HandGrasp-v0"


def register_envs() -> None:
    """Register `coda/HandGrasp-v0` with Gymnasium now (imports Gymnasium)."""
    from services.hand import register_envs as register

    register()


class _RegisterWithGymnasium(importlib.abc.MetaPathFinder):
    """Registers the env right after the `gymnasium` package finishes importing, then leaves.

    Only the import itself consumes the hook: a bare `importlib.util.find_spec("gymnasium")`
    (an availability check) leaves it in place for the real import.
    """

    def find_spec(self, fullname, path, target=None):
        if fullname != "gymnasium" or self not in sys.meta_path:
            return None
        at = sys.meta_path.index(self)
        sys.meta_path.remove(self)  # the other finders find the package itself
        try:
            spec = None
            for finder in sys.meta_path:
                find = getattr(finder, "find_spec", None)
                spec = find(fullname, path, target) if find else None
                if spec is not None:
                    break
        finally:
            sys.meta_path.insert(at, self)
        loader = getattr(spec, "loader", None)
        if loader is None or not hasattr(loader, "exec_module"):
            return spec
        exec_module = loader.exec_module
        hook = self

        def exec_then_register(module):
            if hook in sys.meta_path:
                sys.meta_path.remove(hook)
            exec_module(module)
            register_envs()

        loader.exec_module = exec_then_register  # this spec's own loader instance
        return spec


if "gymnasium" in sys.modules:
    register_envs()
elif not any(isinstance(f, _RegisterWithGymnasium) for f in sys.meta_path):
    sys.meta_path.insert(0, _RegisterWithGymnasium())
