"""The generated docs: ``make report`` renders docs/results.md and docs/benchmarks.md from
docs/data/*.json, and the committed docs are what the committed data gives."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def _load(name: str):
    spec = importlib.util.spec_from_file_location(name, REPO / "scripts" / f"{name}.py")
    assert spec and spec.loader
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return mod


report = _load("report")
bench_record = _load("bench_record")


def test_committed_docs_are_what_the_data_renders():
    assert report.main(["--check"]) == 0, "run `make report` and commit docs/"


def test_every_doc_is_short_and_says_what_it_covers():
    for path in report.DOCS.values():
        text = path.read_text()
        assert text.count("\n") <= 300, f"{path.name} is over 300 lines"
        assert "What this page covers" in text.split("\n## ")[0]


def test_placeholders_render_from_a_record_and_name_what_is_missing(tmp_path, monkeypatch):
    monkeypatch.setattr(report, "DATA", tmp_path)
    rec = {
        "name": "toy",
        "command": "python -m bench.toy --json",
        "started": "2026-12-23 10:00 UTC",
        "wall_seconds": 1.5,
        "load_before": [0.5, 0.4, 0.3],
        "machine": "2 cores",
        "commit": "abc1234",
        "result": {"ticks_per_s": 21000.0, "inner": {"p99_ms": 0.1234567}},
    }
    (tmp_path / "toy.json").write_text(json.dumps(rec))
    out = report.render(
        "# T\n{{ run toy }}\n{{ table toy }}\nrate {{ value toy inner.p99_ms }}\n{{ run gone }}"
    )
    assert "`python -m bench.toy --json` · 2026-12-23 10:00 UTC" in out
    assert "load average 0.5 before" in out and "commit abc1234" in out
    assert "| `ticks_per_s` | 21 000 | `inner.p99_ms` | 0.1235 |" in out
    assert "rate 0.1235" in out
    assert "Not recorded yet: `python scripts/bench_record.py gone" in out
    with pytest.raises(KeyError, match=r"no 'inner\.nope'"):
        report.render("# T\n{{ value toy inner.nope }}")


def test_bench_record_keeps_the_last_json_line_with_its_provenance(tmp_path, monkeypatch):
    monkeypatch.setattr(bench_record, "DATA", tmp_path)
    code = "print('table'); print('{\"x\": 1.5}')"
    rec = bench_record.record("toy", [sys.executable, "-c", code])
    saved = json.loads((tmp_path / "toy.json").read_text())
    assert saved == rec and saved["result"] == {"x": 1.5}
    assert len(saved["load_before"]) == 3 and saved["wall_seconds"] >= 0
    with pytest.raises(SystemExit, match="not JSON"):
        bench_record.record("bad", [sys.executable, "-c", "print('no json')"])
    assert not (tmp_path / "bad.json").exists()
