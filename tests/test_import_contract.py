"""The layer contracts of ``pyproject.toml`` (``[tool.importlinter]``), checked by
import-linter over the whole import graph (indirect imports included): the synchronous
cores (``backend.sim``, ``backend.learners``, ``backend.loop``) import nothing of
``backend.api``, ``backend.sessions`` or ``backend.storage``, and nothing in ``backend``
imports ``research``, ``bench`` or the tests."""

from __future__ import annotations

import subprocess
import sys
import tomllib
from pathlib import Path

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


def test_the_import_graph_keeps_every_contract():
    # In a child process: import-linter configures logging with dictConfig, which disables
    # every logger already made in the process (asyncio's, the backend's) for the tests
    # that run after it.
    run = subprocess.run(
        [sys.executable, "-c", LINT],
        cwd=REPO,  # the packages are found from the repository root
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert run.returncode == 0, run.stdout + run.stderr
    assert f"Contracts: {len(_contracts())} kept, 0 broken." in run.stdout


LINT = """
import sys
from importlinter.cli import lint_imports
sys.exit(lint_imports(config_filename="pyproject.toml", no_cache=True))
"""
