"""The layer contracts of ``pyproject.toml`` (``[tool.importlinter]``), checked by
import-linter over the whole import graph (indirect imports included): the synchronous
cores (``backend.sim``, ``backend.learners``, ``backend.loop``) import nothing of
``backend.api``, ``backend.sessions`` or ``backend.storage``, and nothing in ``backend``
imports ``research``, ``bench`` or the tests."""

from __future__ import annotations

import tomllib
from pathlib import Path

import pytest
from importlinter.cli import EXIT_STATUS_SUCCESS, lint_imports

REPO = Path(__file__).resolve().parents[1]
PYPROJECT = REPO / "pyproject.toml"


def _contracts() -> list[dict]:
    return tomllib.loads(PYPROJECT.read_text())["tool"]["importlinter"]["contracts"]


def test_the_contracts_say_what_the_layers_require():
    # A contract loosened or dropped in pyproject.toml must fail here, not pass silently.
    got = {
        frozenset(c["source_modules"]): set(c["forbidden_modules"])
        for c in _contracts()
        if c["type"] == "forbidden"
    }
    cores = frozenset({"backend.sim", "backend.learners", "backend.loop"})
    assert {"backend.api", "backend.sessions", "backend.storage"} <= got[cores]
    assert {"research", "bench", "tests"} <= got[frozenset({"backend"})]
    assert not any(c.get("allow_indirect_imports") for c in _contracts())


def test_the_import_graph_keeps_every_contract(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
):
    monkeypatch.chdir(REPO)  # the packages are found from the repository root
    status = lint_imports(config_filename=str(PYPROJECT), no_cache=True)
    report = capsys.readouterr().out
    assert status == EXIT_STATUS_SUCCESS, report
    assert f"Contracts: {len(_contracts())} kept, 0 broken." in report
