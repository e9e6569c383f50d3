"""Load an exported study with LeRobot's own loader and check it against what the samples
table says: ``python tests/lerobot_load_check.py ROOT EXPECTED.json`` (run by
tests/test_study_lerobot_load.py with an interpreter that has the standalone
``lerobot-dataset`` package, imported as ``ledataset``; prints ``ok`` and exits 0, else an
AssertionError).

``EXPECTED.json`` holds ``features`` (name -> shape), ``episodes`` (per episode
``[from, to]``), ``frames`` (``{index: {feature: value}}`` for a few frames) and
``total_frames``. Only the standard library, numpy and ledataset are used here: this file
runs outside the project's environment.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
from ledataset.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata


def main(root: str, expected_path: str) -> int:
    want = json.loads(Path(expected_path).read_text())
    meta = LeRobotDatasetMetadata("rgame/study", root=root)
    ds = LeRobotDataset("rgame/study", root=root)
    assert ds.meta.info["codebase_version"] == "v3.0", ds.meta.info["codebase_version"]
    assert len(ds) == want["total_frames"] == meta.total_frames, (len(ds), want["total_frames"])
    assert meta.total_episodes == len(want["episodes"]), meta.total_episodes
    for name, shape in want["features"].items():
        assert name in ds.features, name
        assert list(ds.features[name]["shape"]) == shape, (name, ds.features[name]["shape"])
    # episode boundaries as LeRobot reads them
    for k, (lo, hi) in enumerate(want["episodes"]):
        ep = meta.episodes[k]
        assert (ep["dataset_from_index"], ep["dataset_to_index"]) == (lo, hi), (k, ep)
        first, last = ds[lo], ds[hi - 1]
        assert int(first["episode_index"]) == k and int(first["frame_index"]) == 0
        assert int(last["frame_index"]) == hi - lo - 1
        if "next.done" in want["features"]:
            assert bool(last["next.done"]) and (hi - lo == 1 or not bool(ds[hi - 2]["next.done"]))
    # values of a few frames (LeRobot hands out torch tensors)
    for index, values in want["frames"].items():
        item = ds[int(index)]
        for name, v in values.items():
            got = np.asarray(item[name].numpy() if hasattr(item[name], "numpy") else item[name])
            assert np.allclose(got.reshape(-1), np.asarray(v, dtype=float).reshape(-1),
                               atol=1e-5, equal_nan=True), (index, name, got, v)  # fmt: skip
        assert item["task"] == want["task"], item["task"]
    print("ok")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1], sys.argv[2]))
