"""research.plots: PNGs from real evaluate_policy output, and the learning curve."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from research.evaluate_policy import evaluate_task
from research.plots import (
    DPI,
    FIGSIZE,
    LearningCurve,
    learning_curve,
    load_results,
    main,
    plot_learning_curve,
    plot_success_per_location,
)

pytestmark = pytest.mark.slow  # research runs of several seconds each: not in test-fast

LOCS = (1, 4)
TICKS = 150  # short trials: the structure is what is tested, not the rates


@pytest.fixture(scope="module")
def results_json(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The JSON evaluate_policy prints, made by its own functions on 2 locations."""
    res = evaluate_task(
        "goalie", ("hcc", "sogp"), (0, 1), trials=1, locations=LOCS, max_ticks=TICKS
    )
    doc = {"goalie": {name: row.to_dict() for name, row in res.items()}, "wall_seconds": 1.0}
    p = tmp_path_factory.mktemp("ev") / "ev.txt"
    p.write_text("GOALIE table text first\n" + json.dumps(doc) + "\n")
    return p


def _png_size(path: Path) -> tuple[int, int]:
    with Image.open(path) as im:
        assert im.format == "PNG"
        return im.size


def test_success_per_location_png(results_json: Path, tmp_path: Path) -> None:
    rows = load_results([results_json])["goalie"]
    assert [r.row for r in rows] == ["hcc", "sogp"]
    assert all(len(r.attempts) == len(LOCS) and (r.attempts == 2).all() for r in rows)
    path = plot_success_per_location("goalie", rows, tmp_path, locations=LOCS)
    assert path == tmp_path / "success_per_location_goalie.png"
    assert path.stat().st_size > 5000
    assert _png_size(path) == (int(FIGSIZE[0] * DPI), int(FIGSIZE[1] * DPI))


def test_command_writes_pngs_and_json(
    results_json: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["--results", str(results_json), "--out", str(tmp_path), "--json"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["pngs"] == [str(tmp_path / "success_per_location_goalie.png")]
    assert Path(out["pngs"][0]).stat().st_size > 0


def _bad(tmp_path: Path, doc: object) -> Path:
    p = tmp_path / "bad.json"
    p.write_text(json.dumps(doc))
    return p


def test_bad_input_is_a_clear_error(
    results_json: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    good = json.loads(results_json.read_text().splitlines()[-1])["goalie"]
    missing = {"goalie": {"hcc": {k: v for k, v in good["hcc"].items() if k != "per_location"}}}
    with pytest.raises(ValueError, match=r"missing keys \['per_location'\]"):
        load_results([_bad(tmp_path, missing)])
    with pytest.raises(ValueError, match="unknown task 'tennis'"):
        load_results([_bad(tmp_path, {"tennis": good})])
    with pytest.raises(ValueError, match="unknown row 'svm'"):
        load_results([_bad(tmp_path, {"goalie": {"svm": good["hcc"]}})])
    broken = {"goalie": {"hcc": {**good["hcc"], "per_location": ["3/2"]}}}
    with pytest.raises(ValueError, match="0 <= s <= n"):
        load_results([_bad(tmp_path, broken)])
    (tmp_path / "x.txt").write_text("a table\nno json here\n")
    with pytest.raises(ValueError, match="last line is not JSON"):
        load_results([tmp_path / "x.txt"])
    # the command reports it as a usage error (exit 2) and writes nothing
    with pytest.raises(SystemExit) as exc:
        main(["--results", str(_bad(tmp_path, missing)), "--out", str(tmp_path / "img")])
    assert exc.value.code == 2
    assert "missing keys" in capsys.readouterr().err
    assert not (tmp_path / "img").exists()


def test_learning_curve(tmp_path: Path) -> None:
    curve = learning_curve(
        "goalie",
        "sogp",
        [200, 20],
        seeds=[0],
        locations=(4,),
        max_ticks=TICKS,
        hgc_rounds=1,
        hgc_episode_ticks=TICKS,
        hgc_gate="correction",
    )
    assert curve.sizes == [20, 200]
    ticks = [t[0] for t in curve.demonstration_ticks]
    assert 0 < ticks[0] < ticks[1] <= curve.recorded_ticks[0]
    rates = np.array([*curve.rates, curve.hcc_rates])
    assert rates.shape == (3, 1) and ((rates >= 0) & (rates <= 1)).all()
    (h,) = curve.hgc  # one tutelage run of one round, HCC in control from the start
    assert h["rounds"] == 1 and 0 < h["demonstration_ticks"] <= TICKS and 0 <= h["rate"] <= 1
    d = curve.to_dict()
    assert d["mean_demonstration_ticks"] == [float(t) for t in ticks]
    assert d["hgc_gate"] == "correction"
    path = plot_learning_curve(curve, tmp_path)
    assert path.name == "learning_curve_goalie_sogp.png"
    assert _png_size(path) == (int(FIGSIZE[0] * DPI), int(FIGSIZE[1] * DPI))
    # a saved --json output re-plots through the command
    saved = tmp_path / "lc.txt"
    saved.write_text("log line\n" + json.dumps({"learning_curve": d}) + "\n")
    assert LearningCurve.from_dict(d).to_dict() == d
    assert main(["--curve", str(saved), "--out", str(tmp_path / "re")]) == 0
    assert (tmp_path / "re" / "learning_curve_goalie_sogp.png").stat().st_size > 5000
    with pytest.raises(ValueError, match="not a learning curve"):
        LearningCurve.from_dict({"task": "goalie"})
    with pytest.raises(ValueError, match="unknown learner"):
        learning_curve("goalie", "svm", [10])
    with pytest.raises(ValueError, match="sizes must be positive"):
        learning_curve("goalie", "sogp", [0])


def test_rows_split_per_seed_pool_to_the_joint_run(results_json: Path, tmp_path: Path) -> None:
    """evaluate_policy run once per seed and pooled gives the row of one run over both."""
    files = []
    for s in (0, 1):
        res = evaluate_task("goalie", ("hcc",), (s,), trials=1, locations=LOCS, max_ticks=TICKS)
        f = tmp_path / f"seed{s}.txt"
        f.write_text(json.dumps({"goalie": {"hcc": res["hcc"].to_dict()}}) + "\n")
        files.append(f)
    joint = json.loads(results_json.read_text().splitlines()[-1])["goalie"]["hcc"]
    merged = tmp_path / "merged.json"
    argv = ["--results", *map(str, files), "--pool", "--save-merged", str(merged)]
    assert main([*argv, "--out", str(tmp_path / "img")]) == 0
    pooled = json.loads(merged.read_text())["goalie"]["hcc"]
    for key in ("rates", "mean", "std", "per_location"):
        assert pooled[key] == joint[key], key
    # without --pool the later file's row replaces the earlier one
    (only,) = load_results(files)["goalie"]
    assert only.rates == joint["rates"][1:]


def test_every_known_row_has_a_colour_of_its_own() -> None:
    from research.evaluate_policy import KNOWN_ROWS
    from research.plots import ROW_COLOURS

    assert set(KNOWN_ROWS) <= set(ROW_COLOURS)
    colours = [ROW_COLOURS[r] for r in KNOWN_ROWS]
    assert len(set(colours)) == len(colours)
