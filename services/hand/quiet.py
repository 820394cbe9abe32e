"""pybullet, imported without its "pybullet build time" banner (every module that needs it
imports it from here, so the banner never shows whichever is imported first)."""

from __future__ import annotations

import os


def import_pybullet_quietly():
    """pybullet writes "pybullet build time: ..." to stderr from C on import, in every process
    that loads it; it says nothing a user needs, so file descriptor 2 points at /dev/null while
    the module loads (C stdio flushed before it is restored)."""
    import ctypes
    import sys

    if "pybullet" in sys.modules:
        return sys.modules["pybullet"]
    try:
        sys.stderr.flush()
        saved = os.dup(2)
    except (OSError, ValueError, AttributeError):  # no usable stderr: nothing to silence
        import pybullet

        return pybullet
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 2)
        import pybullet

        ctypes.CDLL(None).fflush(None)
    finally:
        os.dup2(saved, 2)
        os.close(saved)
        os.close(devnull)
    return pybullet
