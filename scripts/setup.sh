#!/usr/bin/env bash
# Create .venv with Python 3.11 (pybullet has no wheels past 3.11) and install exactly what
# requirements.lock pins (every file checked against its hash), then the project itself.
# Prefers uv (seconds); CODA_SETUP=pip, or no way to get uv, takes the plain pip path, which
# installs the same lock. `make lock` refreshes the lock from pyproject.toml.
set -euo pipefail
cd "$(dirname "$0")/.."
VENV=.venv
LOCK=requirements.lock
MODE=${CODA_SETUP:-uv}
if [ ! -x "$VENV/bin/python" ] || ! "$VENV/bin/python" -c 'import sys; assert sys.version_info[:2] == (3, 11)' 2>/dev/null; then
  rm -rf "$VENV"
  if command -v python3.11 >/dev/null 2>&1; then
    python3.11 -m venv "$VENV"
  else
    command -v uv >/dev/null 2>&1 || python3 -m pip install --quiet --user uv
    UV=$(command -v uv || echo "$HOME/.local/bin/uv")
    "$UV" venv --python 3.11 --seed "$VENV"
  fi
fi
if [ "$MODE" = uv ] && [ ! -x "$VENV/bin/uv" ]; then
  # The installer is pinned in the lock as well: bootstrap that very version.
  UV_PIN=$(sed -n 's/^uv==\([^ ;]*\).*/\1/p' "$LOCK")
  "$VENV/bin/python" -m pip install --quiet "uv==$UV_PIN" 2>/dev/null || MODE=pip
fi
if [ "$MODE" = uv ] && [ -x "$VENV/bin/uv" ]; then
  "$VENV/bin/uv" pip sync --quiet --require-hashes --python "$VENV/bin/python" "$LOCK"
  "$VENV/bin/uv" pip install --quiet --no-deps --no-build-isolation --python "$VENV/bin/python" -e .
else
  "$VENV/bin/python" -m pip install --quiet --require-hashes -r "$LOCK"
  "$VENV/bin/python" -m pip install --quiet --no-deps --no-build-isolation -e .
fi
echo "setup: $("$VENV/bin/python" --version) in $VENV, $(grep -c '^[A-Za-z0-9_.-]*==' "$LOCK") locked packages ($MODE)"
