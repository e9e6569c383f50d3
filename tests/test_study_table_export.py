"""The whole-study Parquet and CSV exports (backend/studies/table_export.py): the LeRobot
export's frames with the episode's facts beside each, values against the samples table,
excluded participants absent unless asked for, streamed a batch at a time, and the same
background job and download as the LeRobot export."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.csv as pacsv
import pyarrow.parquet as pq
import pytest
from crowd_log import D_IN, D_OUT
from service_client import admin_headers, migrate, open_client
from sqlalchemy import Engine, create_engine, select
from sqlalchemy.orm import Session
from test_study_dataset import _frames, _study

from backend.sim.aibo_spaces import AIBO_ACTUATION, AIBO_PERCEPTION
from backend.storage.models import Participant, ParticipantTrial, PlaySession, SampleRecord
from backend.studies.dataset import write_study_lerobot
from backend.studies.table_export import EPISODE_COLUMNS, write_study_table


@pytest.fixture
def engine(tmp_path: Path) -> Engine:
    e = create_engine(migrate(f"sqlite:///{tmp_path / 'study.db'}"))
    yield e
    e.dispose()


def _csv_vectors(t: pa.Table, name: str, dims: tuple[str, ...]) -> np.ndarray:
    return np.stack([t.column(f"{name}.{d}").to_numpy() for d in dims], axis=1)


def test_parquet_and_csv_hold_the_lerobot_frames_and_the_episode_facts(
    engine: Engine, tmp_path: Path
):
    sid, users = _study(engine)
    write_study_lerobot(engine, sid, tmp_path / "ds", batch_rows=16)
    lerobot = _frames(tmp_path / "ds")
    eps = pq.read_table(tmp_path / "ds/meta/episodes/chunk-000/file-000.parquet").to_pylist()
    seen: list[tuple[int, int]] = []
    info = write_study_table(engine, sid, tmp_path / "f.parquet", "parquet", batch_rows=16,
                             progress=lambda d, t: seen.append((d, t)))  # fmt: skip
    pf = pq.ParquetFile(tmp_path / "f.parquet")
    # streamed: a row group per database batch (16 ticks at most), never the whole study
    assert pf.metadata.num_row_groups > 1
    assert max(pf.metadata.row_group(i).num_rows for i in range(pf.metadata.num_row_groups)) <= 16
    table = pf.read()
    n = len(lerobot["index"])
    assert table.num_rows == info["total_frames"] == n and info["total_episodes"] == len(eps)
    assert seen[-1] == (n, n)
    assert table.column_names[: len(EPISODE_COLUMNS)] == [c for c, _ in EPISODE_COLUMNS]
    # every per-frame column of the LeRobot export, value for value
    for name, want in lerobot.items():
        got = np.array(table.column(name).to_pylist())
        assert (
            np.allclose(got, want, equal_nan=True) if got.dtype.kind == "f" else (got == want).all()
        ), name
    assert np.array(table.column("observation.state").to_pylist()).shape == (n, D_IN)
    # the episode's facts on each of its frames
    with Session(engine) as db:
        public = dict(db.execute(select(PlaySession.id, PlaySession.public_id)).all())
        trials = {
            (t.participant_id, t.index): t.session_id for t in db.scalars(select(ParticipantTrial))
        }
        pids = dict(db.execute(select(Participant.user_id, Participant.id)).all())
    cols = {c: table.column(c).to_pylist() for c, _ in EPISODE_COLUMNS}
    for k, e in enumerate(eps):
        lo, hi = e["dataset_from_index"], e["dataset_to_index"]
        for c in ("participant_index", "participant_id", "condition", "trial_index",
                  "practice", "start_location", "episode_number", "success"):  # fmt: skip
            assert set(cols[f"rgame/{c}"][lo:hi]) == {e[f"rgame/{c}"]}, (k, c)
        assert set(lerobot["episode_index"][lo:hi]) == {k}
    # the session column names the trial's session, by its public id
    p0 = pids[users[0]]
    first_real = public[trials[(p0, 1)]]
    lo = eps[2]["dataset_from_index"]
    assert cols["rgame/session"][lo] == first_real
    assert set(cols["rgame/participant_index"]) == {0, 2}  # the excluded one (1) left out
    # the participants CSV's id beside it, to join the two
    assert set(cols["rgame/participant_id"]) == {pids[users[0]], pids[users[2]]}

    # CSV: the same frames, a column per vector dimension named after it
    info_csv = write_study_table(engine, sid, tmp_path / "f.csv", "csv", batch_rows=16)
    csv = pacsv.read_csv(tmp_path / "f.csv")
    assert csv.num_rows == info_csv["total_frames"] == n
    assert f"observation.state.{AIBO_PERCEPTION.names[0]}" in csv.column_names
    assert f"complementary_info.policy_action.{AIBO_ACTUATION.names[-1]}" in csv.column_names
    state = _csv_vectors(csv, "observation.state", AIBO_PERCEPTION.names)
    action = _csv_vectors(csv, "action", AIBO_ACTUATION.names)
    assert state.shape == (n, D_IN) and action.shape == (n, D_OUT)
    assert np.allclose(state, lerobot["observation.state"], atol=1e-6)
    assert np.allclose(action, lerobot["action"], atol=1e-6)
    for c in ("complementary_info.source", "next.done", "episode_index", "index",
              "rgame/trial_index", "rgame/participant_index"):  # fmt: skip
        assert csv.column(c).to_pylist() == table.column(c).to_pylist(), c
    # and against the samples table directly: the first participant's first real trial
    with Session(engine) as db:
        log = db.scalars(
            select(SampleRecord)
            .where(SampleRecord.session_id == trials[(p0, 1)])
            .order_by(SampleRecord.tick)
        ).all()
    for i, r in enumerate(log):
        assert np.allclose(state[lo + i], r.perception, atol=1e-6)
        assert np.allclose(action[lo + i], r.applied_action, atol=1e-6)
        assert csv.column("complementary_info.confidence")[lo + i].as_py() == pytest.approx(
            r.learner_confidence, abs=1e-6
        )


def test_excluded_participants_only_when_asked(engine: Engine, tmp_path: Path):
    sid, _ = _study(engine)
    for fmt in ("parquet", "csv"):
        default = write_study_table(engine, sid, tmp_path / f"d.{fmt}", fmt)  # type: ignore[arg-type]
        asked = write_study_table(engine, sid, tmp_path / f"a.{fmt}", fmt,  # type: ignore[arg-type]
                                  include_excluded=True)  # fmt: skip
        read = pq.read_table if fmt == "parquet" else pacsv.read_csv
        d, a = read(tmp_path / f"d.{fmt}"), read(tmp_path / f"a.{fmt}")
        assert set(d.column("rgame/participant_index").to_pylist()) == {0, 2}
        assert set(a.column("rgame/participant_index").to_pylist()) == {0, 1, 2}
        assert set(a.column("complementary_info.collector_id").to_pylist()) == {0, 1, 2}
        assert a.num_rows == asked["total_frames"] > d.num_rows == default["total_frames"]
    with pytest.raises(ValueError, match="format"):
        write_study_table(engine, sid, tmp_path / "x", "xlsx")  # type: ignore[arg-type]
    with pytest.raises(LookupError):
        write_study_table(engine, 999, tmp_path / "y.csv", "csv")


def test_parquet_and_csv_exports_run_as_background_jobs(tmp_path: Path):
    url = migrate(f"sqlite:///{tmp_path / 'api.db'}")
    engine = create_engine(url)
    sid, _ = _study(engine)
    c = open_client(url)
    try:
        adm = admin_headers(c)
        sizes = {}
        for fmt, media in (("parquet", "application/vnd.apache.parquet"), ("csv", "text/csv")):
            r = c.post(f"/api/studies/{sid}/exports", json={"format": fmt}, headers=adm)
            assert r.status_code == 202, r.text
            job = r.json()
            assert job["format"] == fmt and not job["include_excluded"]
            c.app.state.study_exports.wait(job["id"], 60)
            done = c.get(f"/api/studies/{sid}/exports/{job['id']}", headers=adm).json()
            assert done["state"] == "done" and done["progress"] == 1.0 and done["frames"] > 0
            z = c.get(f"/api/studies/{sid}/exports/{job['id']}/download", headers=adm)
            assert z.status_code == 200 and z.headers["content-type"].startswith(media)
            assert len(z.content) == done["bytes"]
            assert f"ds-ugs-frames.{fmt}" in z.headers["content-disposition"]
            t = (
                pq.read_table(io.BytesIO(z.content))
                if fmt == "parquet"
                else pacsv.read_csv(io.BytesIO(z.content))
            )
            assert t.num_rows == done["frames"]
            assert set(t.column("rgame/participant_index").to_pylist()) == {0, 2}
            sizes[fmt] = done["frames"]
        assert sizes["parquet"] == sizes["csv"]
        bad = c.post(f"/api/studies/{sid}/exports", json={"format": "xlsx"}, headers=adm)
        assert bad.status_code == 422
    finally:
        c.__exit__(None, None, None)
        engine.dispose()
