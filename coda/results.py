"""docs/RESULTS.md: one section per benchmark, rewritten by the benchmark that measured it,
each with the machine, the date and the exact command, so every figure can be re-run."""

from __future__ import annotations

import json
import os
import platform
import re
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "docs" / "RESULTS.md"
HEADER = """# Results

Every figure below was measured by the command shown with it, on the machine shown with it.
Each `coda bench` run rewrites its own section (and its JSON under `docs/results/`). Run
them one at a time on an otherwise idle machine: two benchmarks side by side share the two
cores and halve each other's rates.
"""


def machine() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    mem = ""
    try:
        kb = int(Path("/proc/meminfo").read_text().split()[1])
        mem = f", {kb / 1024 / 1024:.0f} GiB RAM"
    except (OSError, ValueError, IndexError):
        pass
    return (
        f"{os.cpu_count()} cores ({cpu}){mem}, {platform.system()} {platform.release()}, "
        f"Python {platform.python_version()}"
    )


def command_line() -> str:
    args = sys.argv[1:]
    return "coda " + " ".join(args) if args else "coda"


def markdown_table(rows: list[dict[str, Any]], columns: list[tuple[str, str]]) -> str:
    """columns: (key, header); floats shown with 3 significant digits."""

    def cell(v: Any) -> str:
        if isinstance(v, float):
            return f"{v:.3g}" if abs(v) < 1e4 else f"{v:,.0f}"
        if isinstance(v, int) and not isinstance(v, bool):
            return f"{v:,}"
        return str(v)

    head = "| " + " | ".join(h for _, h in columns) + " |"
    rule = "|" + "---|" * len(columns)
    body = ["| " + " | ".join(cell(r.get(k, "")) for k, _ in columns) + " |" for r in rows]
    return "\n".join([head, rule, *body])


def _replace(path: Path, text: str) -> None:
    """Write `text` beside `path` and rename it over, so no reader sees half a file."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def save_json(name: str, data: dict, json_path: str | None = None,
              results: Path = RESULTS) -> Path:
    """Save a benchmark's figures (results/NAME.json beside `results` unless `json_path`)."""
    stamp = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    out = Path(json_path) if json_path else results.parent / "results" / f"{name}.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    _replace(
        out,
        json.dumps(
            {"bench": name, "command": command_line(), "machine": machine(), "date": stamp, **data},
            indent=2,
            default=str,
        ),
    )
    return out


def write_section(
    name: str,
    title: str,
    markdown: str,
    data: dict,
    json_path: str | None = None,
    results: Path = RESULTS,
) -> Path:
    """Replace (or append) the `name` section of RESULTS.md and save the JSON beside it."""
    stamp = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    section = (
        f"<!-- bench:{name} -->\n## {title}\n\n"
        f"Command: `{command_line()}`  \nMachine: {machine()}  \nDate: {stamp}\n\n"
        f"{markdown.strip()}\n<!-- /bench:{name} -->\n"
    )
    # The JSON first, then the Markdown, each replaced whole: a reader that waits for the
    # section to appear (`coda bench paired` chained after a run) then finds its new JSON.
    out = save_json(name, data, json_path, results)
    results.parent.mkdir(parents=True, exist_ok=True)
    text = results.read_text() if results.exists() else HEADER
    pattern = re.compile(rf"<!-- bench:{name} -->.*?<!-- /bench:{name} -->\n", re.S)
    text = (
        pattern.sub(lambda _: section, text)
        if pattern.search(text)
        else text.rstrip() + "\n\n" + section
    )
    _replace(results, text)
    return out
