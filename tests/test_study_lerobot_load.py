"""An exported study loaded by LeRobot's own ``LeRobotDataset(repo_id, root=path)``: the
standalone ``lerobot-dataset`` 0.4.4 package (``ledataset``, codebase v3.0, Python 3.11),
which needs torch and torchvision besides (it imports both without declaring them) and
pins numpy below 2.3. It lives in an interpreter of its own so the service's environment
keeps its numpy: ``make lerobot-venv`` makes ``.venv-lerobot``; ``RGAME_LEDATASET_PYTHON``
names another. The check itself is ``tests/lerobot_load_check.py``: features and shapes,
episode boundaries and a few frames' values against the samples table; a session's own
export (``backend/storage/dataset.py``) goes through the same loader."""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
from crowd_log import add_session, add_user
from service_client import migrate
from sqlalchemy import create_engine, select
from sqlalchemy.orm import Session
from test_study_dataset import _study

from backend.sim.aibo_spaces import AIBO_ACTUATION, AIBO_PERCEPTION
from backend.storage.dataset import write_lerobot
from backend.storage.models import Participant, ParticipantTrial, SampleRecord
from backend.studies.dataset import SOURCE_CODES, write_study_lerobot

REPO = Path(__file__).resolve().parents[1]
CHECK = REPO / "tests" / "lerobot_load_check.py"


def ledataset_python() -> str:
    """The interpreter that has ``ledataset`` (module docstring)."""
    named = os.environ.get("RGAME_LEDATASET_PYTHON")
    if named:
        return named
    if importlib.util.find_spec("ledataset") is not None:
        return sys.executable
    local = REPO / ".venv-lerobot" / "bin" / "python"
    assert local.exists(), "no interpreter with lerobot-dataset: run `make lerobot-venv`"
    return str(local)


def test_lerobot_loads_the_study_and_sees_what_the_samples_table_holds(tmp_path: Path):
    url = migrate(f"sqlite:///{tmp_path / 'study.db'}")
    engine = create_engine(url)
    try:
        sid, users = _study(engine)
        root = tmp_path / "dataset"
        info = write_study_lerobot(engine, sid, root, batch_rows=16)
        from pyarrow import parquet as pq

        eps = pq.read_table(root / "meta/episodes/chunk-000/file-000.parquet").to_pylist()
        with Session(engine) as db:
            trial = db.scalar(
                select(ParticipantTrial)
                .join(Participant)
                .where(Participant.user_id == users[0], ParticipantTrial.index == 1)
            )
            log = db.scalars(
                select(SampleRecord)
                .where(SampleRecord.session_id == trial.session_id)
                .order_by(SampleRecord.tick)
            ).all()
        lo = eps[2]["dataset_from_index"]  # the first real trial's first episode
        codes = {"demonstrator": SOURCE_CODES["human"], "learner": SOURCE_CODES["learner"],
                 "default": SOURCE_CODES["default"]}  # fmt: skip
        frames = {
            str(lo + i): {
                "observation.state": np.asarray(r.perception).tolist(),
                "action": np.asarray(r.applied_action).tolist(),
                "complementary_info.policy_action": np.asarray(r.learner_action).tolist(),
                "complementary_info.confidence": [r.learner_confidence],
                "complementary_info.source": [codes[r.source.value]],
                "complementary_info.is_intervention": [float(r.source.value == "demonstrator")],
                "complementary_info.collector_id": [0],
                "next.reward": [1.0 if r.tick == 5 else 0.0],
            }
            for i, r in enumerate(log[: eps[2]["length"]])
            if i in (0, 5, 7, eps[2]["length"] - 1)
        }
        expected = {
            "total_frames": info["total_frames"],
            "features": {n: f["shape"] for n, f in info["features"].items()},
            "episodes": [[e["dataset_from_index"], e["dataset_to_index"]] for e in eps],
            "frames": frames,
            "task": eps[0]["tasks"][0],
        }
        path = tmp_path / "expected.json"
        path.write_text(json.dumps(expected))
    finally:
        engine.dispose()
    _load(root, path, tmp_path)


def _load(root: Path, expected: Path, tmp_path: Path) -> None:
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "HF_DATASETS_OFFLINE": "1",
           "HF_HOME": str(tmp_path / "hf"), "OMP_NUM_THREADS": "1"}  # fmt: skip
    r = subprocess.run(
        [ledataset_python(), str(CHECK), str(root), str(expected)],
        capture_output=True,
        text=True,
        timeout=600,
        env=env,
    )
    assert r.returncode == 0 and r.stdout.strip().endswith("ok"), r.stdout + r.stderr


def test_lerobot_loads_a_session_export_too(tmp_path: Path):
    # the per-session export (backend/storage/dataset.py) through the same loader
    url = migrate(f"sqlite:///{tmp_path / 'session.db'}")
    engine = create_engine(url)
    try:
        sid = add_session(engine, add_user(engine), 60, seed=4, episodes=3)
        root = tmp_path / "session"
        info = write_lerobot(
            engine, sid, root, perception=AIBO_PERCEPTION.names,
            actuation=AIBO_ACTUATION.names, fps=30, task="Score a goal.", robot_type="aibo",
        )  # fmt: skip
        from pyarrow import parquet as pq

        eps = pq.read_table(root / "meta/episodes/chunk-000/file-000.parquet").to_pylist()
        with Session(engine) as db:
            log = db.scalars(
                select(SampleRecord)
                .where(SampleRecord.session_id == sid)
                .order_by(SampleRecord.tick)
            ).all()
        expected = {
            "total_frames": info["total_frames"],
            "features": {n: f["shape"] for n, f in info["features"].items()},
            "episodes": [[e["dataset_from_index"], e["dataset_to_index"]] for e in eps],
            "frames": {
                str(i): {
                    "observation.state": np.asarray(log[i].perception).tolist(),
                    "action": np.asarray(log[i].applied_action).tolist(),
                }
                for i in (0, 19, 59)
            },
            "task": "Score a goal.",
        }
        path = tmp_path / "expected.json"
        path.write_text(json.dumps(expected))
    finally:
        engine.dispose()
    _load(root, path, tmp_path)
