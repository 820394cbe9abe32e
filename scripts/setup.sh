#!/usr/bin/env bash
# Create .venv with Python 3.11 (pybullet has no wheels past 3.11) and install the project.
# Prefers uv (seconds); falls back to plain pip when uv cannot be had.
set -euo pipefail
cd "$(dirname "$0")/.."
VENV=.venv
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
if [ ! -x "$VENV/bin/uv" ]; then
  "$VENV/bin/python" -m pip install --quiet uv 2>/dev/null || true
fi
if [ -x "$VENV/bin/uv" ]; then
  "$VENV/bin/uv" pip install --quiet --python "$VENV/bin/python" -e '.[dev]'
else
  "$VENV/bin/python" -m pip install --quiet -e '.[dev]'
fi
echo "setup: $("$VENV/bin/python" --version) in $VENV"
