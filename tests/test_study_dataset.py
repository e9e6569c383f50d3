"""The study's LeRobotDataset v3 export: features and shapes in info.json, episode
boundaries, and the frames' values against the samples table (state, applied action, the
learner's proposal and confidence, who acted, rewards and done flags, the anonymised
collector and their reliability); excluded participants absent unless asked for; the
frames split over data files; memory bounded by a batch."""

from __future__ import annotations

import io
import json
import math
import zipfile
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from crowd_log import D_IN, D_OUT, add_session, add_user
from service_client import admin_headers, migrate, open_client
from sqlalchemy import Engine, create_engine, select
from sqlalchemy.orm import Session

from backend.protocol import Source
from backend.storage.models import (
    Participant,
    ParticipantStatus,
    ParticipantTrial,
    SampleRecord,
    Study,
    StudyCondition,
    StudyState,
)
from backend.studies.dataset import SOURCE_CODES, collector_reliability, write_study_lerobot


@pytest.fixture
def engine(tmp_path: Path) -> Engine:
    e = create_engine(migrate(f"sqlite:///{tmp_path / 'study.db'}"))
    yield e
    e.dispose()


def _study(engine: Engine, task: str = "ugs") -> tuple[int, list[int]]:
    """A study with three participants (the second excluded), each with a practice trial
    and two real ones of two episodes each; (study id, their user ids in arrival order)."""
    with Session(engine) as db, db.begin():
        s = Study(slug=f"ds-{task}", title="t", platform="aibo", task=task, state=StudyState.OPEN)
        s.conditions = [StudyCondition(name="arm-a", learner_kind="sogp")]
        db.add(s)
        db.flush()
        sid, cid = s.id, s.conditions[0].id
    users = []
    for i in range(3):
        uid = add_user(engine)
        users.append(uid)
        with Session(engine) as db, db.begin():
            p = Participant(study_id=sid, condition_id=cid, user_id=uid)
            if i == 1:
                p.status = ParticipantStatus.EXCLUDED
            db.add(p)
            db.flush()
            pid = p.id
        for k in range(3):
            sess = add_session(engine, uid, 40 + 10 * k, seed=10 * i + k, episodes=2,
                               goal_at=5 if k == 1 else None)  # fmt: skip
            with Session(engine) as db, db.begin():
                db.add(ParticipantTrial(participant_id=pid, index=k, practice=k == 0,
                                        session_id=sess, trial_ticks=900, start_location=k + 3,
                                        success=k == 2))  # fmt: skip
    return sid, users


def _frames(root: Path) -> dict[str, np.ndarray]:
    files = sorted((root / "data").rglob("*.parquet"))
    t = pq.read_table(files[0]) if len(files) == 1 else None
    cols: dict[str, list] = {}
    for f in files:
        t = pq.read_table(f)
        for name in t.column_names:
            cols.setdefault(name, []).extend(t.column(name).to_pylist())
    return {k: np.array(v) for k, v in cols.items()}


def test_the_study_export_matches_the_samples_table(engine: Engine, tmp_path: Path):
    sid, users = _study(engine)
    root = tmp_path / "ds"
    seen: list[tuple[int, int]] = []
    info = write_study_lerobot(
        engine, sid, root, batch_rows=16, progress=lambda d, t: seen.append((d, t))
    )
    # features and shapes
    feats = info["features"]
    assert info["codebase_version"] == "v3.0" and info["fps"] == 30
    assert (
        feats["observation.state"]["shape"] == [D_IN]
        and len(feats["observation.state"]["names"]) == D_IN
    )
    for name in ("action", "complementary_info.policy_action"):
        assert feats[name]["shape"] == [D_OUT] and feats[name]["dtype"] == "float32"
    for name, dtype in [("next.reward", "float32"), ("next.done", "bool"),
                        ("complementary_info.is_intervention", "bool"),
                        ("complementary_info.source", "int64"),
                        ("complementary_info.confidence", "float32"),
                        ("complementary_info.demonstration_requested", "bool"),
                        ("complementary_info.collector_id", "int64"),
                        ("complementary_info.collector_reliability", "float32")]:  # fmt: skip
        assert feats[name] == {"dtype": dtype, "shape": [1], "names": None}, name
    assert info["rgame"]["source_codes"] == SOURCE_CODES
    assert json.loads((root / "meta" / "info.json").read_text()) == info

    # episodes: 2 participants (the excluded one left out) x 3 trials x 2 episodes
    eps = pq.read_table(root / "meta/episodes/chunk-000/file-000.parquet").to_pylist()
    assert len(eps) == info["total_episodes"] == 12
    assert [e["rgame/participant_index"] for e in eps] == [0] * 6 + [2] * 6
    with Session(engine) as db:  # beside it, the participants CSV's ids to join the two
        pids = dict(db.execute(select(Participant.user_id, Participant.id)).all())
    assert [e["rgame/participant_id"] for e in eps] == [pids[users[0]]] * 6 + [pids[users[2]]] * 6
    assert [e["rgame/trial_index"] for e in eps[:6]] == [0, 0, 1, 1, 2, 2]
    assert [e["rgame/practice"] for e in eps[:6]] == [True, True, False, False, False, False]
    assert [e["rgame/start_location"] for e in eps[:6]] == [3, 3, 4, 4, 5, 5]
    assert {e["rgame/condition"] for e in eps} == {"arm-a"}
    assert [e["rgame/success"] for e in eps[:6]] == [False, False, False, False, True, True]
    frames = _frames(root)
    n = len(frames["index"])
    with Session(engine) as db:
        rows = {
            (r.session_id, r.tick): r
            for r in db.scalars(select(SampleRecord).order_by(SampleRecord.id))
        }
        by_user = dict(db.execute(select(Participant.user_id, Participant.id)).all())
    expected = sum(
        1 for r in rows.values() if r.session_id and _user_of(engine, r.session_id) != users[1]
    )
    assert n == info["total_frames"] == expected
    assert frames["index"].tolist() == list(range(n))
    for k, e in enumerate(eps):
        lo, hi = e["dataset_from_index"], e["dataset_to_index"]
        assert hi - lo == e["length"] > 0 and (k == 0 or lo == eps[k - 1]["dataset_to_index"])
        assert set(frames["episode_index"][lo:hi]) == {k}
        assert frames["frame_index"][lo:hi].tolist() == list(range(hi - lo))
        done = frames["next.done"][lo:hi]
        assert done[-1] and not done[:-1].any()
    assert np.allclose(frames["timestamp"], frames["frame_index"] / 30)

    # frame values against the samples table: the first participant's first real trial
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
    lo = eps[2]["dataset_from_index"]
    for i, r in enumerate(log):
        j = lo + i
        assert np.allclose(frames["observation.state"][j], r.perception)
        assert np.allclose(frames["action"][j], r.applied_action)
        assert np.allclose(frames["complementary_info.policy_action"][j], r.learner_action)
        assert frames["complementary_info.confidence"][j] == pytest.approx(
            r.learner_confidence, abs=1e-6
        )
        code = {Source.DEMONSTRATOR: 0, Source.LEARNER: 1, Source.DEFAULT: 2}[r.source]
        assert frames["complementary_info.source"][j] == code
        assert frames["complementary_info.is_intervention"][j] == (code == 0)
        assert frames["complementary_info.demonstration_requested"][j] == r.demonstration_requested
        assert frames["next.reward"][j] == (1.0 if r.tick == 5 else 0.0)  # the goal's tick
        assert frames["complementary_info.collector_id"][j] == 0
    sources = set(frames["complementary_info.source"].tolist())
    assert sources == {0, 1, 2}
    # each collector's reliability: the participant table's estimate (no crowd version yet)
    with Session(engine) as db:
        judged = collector_reliability(db, db.get(Study, sid))
    for who, uid in ((0, users[0]), (2, users[2])):
        mine = frames["complementary_info.collector_reliability"][
            frames["complementary_info.collector_id"] == who
        ]
        want = judged.get(uid, math.nan)
        assert np.allclose(mine, want, equal_nan=True) and (math.isnan(want) or 0 < want <= 1)
    # stats for every feature; progress reached the total
    stats = json.loads((root / "meta" / "stats.json").read_text())
    assert set(stats) == set(feats) and stats["index"]["count"] == [n]
    assert seen[-1] == (n, n)
    # the task, as LeRobot reads it: a frame indexed by the task's description
    tasks = pq.read_table(root / "meta" / "tasks.parquet")
    assert tasks.column("task_index").to_pylist() == [0]
    assert json.loads(tasks.schema.metadata[b"pandas"])["index_columns"] == ["task"]
    assert eps[0]["tasks"] == tasks.column("task").to_pylist()
    assert by_user  # participants exist


def _user_of(engine: Engine, session_id: int) -> int | None:
    from backend.storage.models import PlaySession

    with Session(engine) as db:
        return db.get(PlaySession, session_id).user_id


def test_excluded_participants_only_when_asked_and_files_split(engine: Engine, tmp_path: Path):
    sid, _ = _study(engine, task="goalie")
    info = write_study_lerobot(engine, sid, tmp_path / "all", include_excluded=True,
                               frames_per_file=100, batch_rows=7)  # fmt: skip
    eps = pq.read_table(tmp_path / "all/meta/episodes/chunk-000/file-000.parquet").to_pylist()
    assert [e["rgame/participant_index"] for e in eps] == [0] * 6 + [1] * 6 + [2] * 6
    files = sorted((tmp_path / "all" / "data").rglob("*.parquet"))
    assert len(files) > 1 and {e["data/file_index"] for e in eps} == set(range(len(files)))
    for e in eps:  # every episode lies in the file it names
        t = (
            pq.read_table(files[e["data/file_index"]], columns=["index"])
            .column("index")
            .to_pylist()
        )
        assert e["dataset_from_index"] in t and e["dataset_to_index"] - 1 in t
    frames = _frames(tmp_path / "all")
    assert info["total_frames"] == len(frames["index"])
    # the goalie: reward 1 on the last frame of a successful episode (the trial's outcome)
    for e in eps:
        last = e["dataset_to_index"] - 1
        assert frames["next.reward"][last] == (1.0 if e["rgame/success"] else 0.0)


def test_the_export_runs_as_a_background_job_with_progress_and_a_download(tmp_path: Path):
    url = migrate(f"sqlite:///{tmp_path / 'api.db'}")
    engine = create_engine(url)
    sid, _ = _study(engine)
    c = open_client(url)
    try:
        adm = admin_headers(c)
        r = c.post(f"/api/studies/{sid}/exports", json={"include_excluded": True}, headers=adm)
        assert r.status_code == 202, r.text
        job = r.json()
        assert job["state"] == "running" and job["format"] == "lerobot"
        c.app.state.study_exports.wait(job["id"], 60)
        done = c.get(f"/api/studies/{sid}/exports/{job['id']}", headers=adm).json()
        assert done["state"] == "done" and done["progress"] == 1.0 and done["episodes"] == 18
        assert done["done"] == done["total"] == done["frames"] > 0
        assert [j["id"] for j in c.get(f"/api/studies/{sid}/exports", headers=adm).json()] == [
            job["id"]
        ]
        z = c.get(f"/api/studies/{sid}/exports/{job['id']}/download", headers=adm)
        assert z.status_code == 200 and z.headers["content-type"] == "application/zip"
        assert len(z.content) == done["bytes"]
        with zipfile.ZipFile(io.BytesIO(z.content)) as f:
            names = set(f.namelist())
            info = json.loads(f.read("meta/info.json"))
        assert {"meta/info.json", "meta/stats.json", "meta/tasks.parquet",
                "meta/episodes/chunk-000/file-000.parquet",
                "data/chunk-000/file-000.parquet"} <= names  # fmt: skip
        assert info["total_frames"] == done["frames"] and info["rgame"]["include_excluded"]
        assert c.get(f"/api/studies/{sid}/exports/999", headers=adm).status_code == 404
    finally:
        c.__exit__(None, None, None)
        engine.dispose()
