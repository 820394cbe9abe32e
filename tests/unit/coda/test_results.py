"""write_section: the section and its JSON, in the order a chained reader needs."""

from __future__ import annotations

import json

from coda import results


def test_a_section_is_replaced_and_its_json_saved(tmp_path):
    md = tmp_path / "RESULTS.md"
    results.write_section("demo", "Demo", "first", {"x": 1}, results=md)
    results.write_section("other", "Other", "kept", {"y": 2}, results=md)
    out = results.write_section("demo", "Demo", "second", {"x": 3}, results=md)
    text = md.read_text()
    assert "second" in text and "first" not in text and "kept" in text
    assert text.count("<!-- bench:demo -->") == 1
    assert json.loads(out.read_text())["x"] == 3
    assert not list(tmp_path.rglob("*.tmp"))


def test_the_json_is_new_before_the_section_appears(tmp_path, monkeypatch):
    """A `coda bench paired` started when the section appears must read the new JSON."""
    md, seen = tmp_path / "RESULTS.md", []
    real = results._replace

    def spy(path, text):
        if path == md:
            seen.append(json.loads((tmp_path / "results" / "demo.json").read_text())["x"])
        real(path, text)

    results.write_section("demo", "Demo", "old", {"x": 1}, results=md)
    monkeypatch.setattr(results, "_replace", spy)
    results.write_section("demo", "Demo", "new", {"x": 2}, results=md)
    assert seen == [2]


def test_a_table_that_fails_does_not_lose_the_run(tmp_path, monkeypatch):
    """A long benchmark's figures are saved before its table is drawn."""
    import argparse

    import pytest

    from coda import cli_bench

    def broken_table() -> str:
        raise KeyError("no name for this split")

    def run(args):
        return "Broken", {"rows": [{"method": "coda", "success": 0.9}]}, broken_table

    monkeypatch.setitem(cli_bench.BENCHES, "broken", cli_bench.Bench("broken", "", run, None))
    md = tmp_path / "RESULTS.md"
    args = argparse.Namespace(which="broken", results=str(md), json=None, section=None)
    with pytest.raises(SystemExit) as exc:
        cli_bench._run(args)
    saved = tmp_path / "results" / "broken.json"
    assert "table failed" in str(exc.value) and "no name for this split" in str(exc.value)
    assert str(saved) in str(exc.value)
    assert json.loads(saved.read_text())["rows"] == [{"method": "coda", "success": 0.9}]
    assert not md.exists()  # the Markdown is left as it was
