"""Every `coda` command the README and docs/*.md show parses with today's CLI, so an example
with a renamed option, a removed subcommand or a wrong value type fails here. (The README's
"Using it" block and docs/memory.md's query examples also run against a real system in
tests/integration/test_readme_examples.py.)"""

from __future__ import annotations

import contextlib
import io
import re
import shlex
from pathlib import Path

import pytest

from coda.cli import build_parser, pass_through

ROOT = Path(__file__).resolve().parents[2]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
# an inline mention such as `coda glove extract --json` names a command without its FILE
WRONG = ("unrecognized arguments", "invalid choice", "invalid int value", "invalid float value",
         "expected one argument", "not allowed with", "ignored explicit argument")
PLACEHOLDER = re.compile(r"…|\.\.\.|\[|\b[A-Z]+\b")


def commands() -> list[tuple[str, str, bool]]:
    """(file, command after `coda `, from a code block?) for every example."""
    out = []
    for path in DOCS:
        text = path.read_text()
        for block in re.findall(r"```[a-z]*\n(.*?)```", text, re.S):
            for line in block.splitlines():
                m = re.match(r"\s*(?:\.venv/bin/)?coda (.*)", line)
                if m:
                    out.append((path.name, re.sub(r"\s+#.*$", "", m.group(1)).strip(), True))
        prose = re.sub(r"```.*?```", "", text, flags=re.S)
        for m in re.finditer(r"`(?:\.venv/bin/)?coda ([^`]+)`", prose):
            cmd = m.group(1).strip()
            if "--" in cmd and not PLACEHOLDER.search(re.sub(r"'[^']*'", "", cmd)):
                out.append((path.name, cmd, False))
    return out


def test_the_docs_show_commands():
    found = commands()
    assert sum(block for *_, block in found) >= 10
    assert any("bench grasp" in c for _, c, _ in found)


@pytest.mark.parametrize("where, command, block", commands(),
                         ids=lambda v: v if isinstance(v, str) else "")
def test_each_example_parses(where, command, block):
    err = io.StringIO()
    try:
        with contextlib.redirect_stderr(err):
            build_parser().parse_args(pass_through(shlex.split(command)))
    except SystemExit as exc:
        said = err.getvalue()
        if exc.code and (block or any(w in said for w in WRONG)):
            pytest.fail(f"{where}: `coda {command}` does not parse:\n{said}")
