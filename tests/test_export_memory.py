"""A long session's Parquet export streams in bounded memory: a real server (subprocess)
sends a 200 000-tick session's ``samples.parquet`` while the peak of its resident memory
is watched; it may grow by at most :data:`BUDGET_MB` over what it held before. The file
is ≈ 65 MB; the export used to build it, and the table behind it, in memory (+514 MB on
this test); a row group at a time it takes ≈ 47 MB."""

from __future__ import annotations

import json
import threading
import urllib.request
from pathlib import Path

import pyarrow.parquet as pq
from service_client import migrate

from bench.admin_load import ADMIN, seed_history
from bench.process_tree import descendants
from bench.session_ramp import serve

ROWS = 200_000
BUDGET_MB = 100


def _status_kb(pid: int, field: str) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith(f"{field}:"):
            return int(line.split()[1])
    raise KeyError(field)


class PeakRss:
    """The peak resident set of ``pid`` from now on: the kernel's own high-water mark
    (``VmHWM``, reset through ``clear_refs``) where it can be reset, and in any case the
    largest ``VmRSS`` seen polling every few milliseconds."""

    def __init__(self, pid: int) -> None:
        self.pid = pid
        self.peak_kb = _status_kb(pid, "VmRSS")
        try:
            Path(f"/proc/{pid}/clear_refs").write_text("5")
            self.hwm = True
        except OSError:
            self.hwm = False
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._poll, daemon=True)
        self._thread.start()

    def _poll(self) -> None:
        while not self._stop.wait(0.005):
            self.peak_kb = max(self.peak_kb, _status_kb(self.pid, "VmRSS"))

    def stop(self) -> int:
        self._stop.set()
        self._thread.join()
        if self.hwm:
            self.peak_kb = max(self.peak_kb, _status_kb(self.pid, "VmHWM"))
        return self.peak_kb


def _login(base: str) -> str:
    body = json.dumps({"username": ADMIN[0], "password": ADMIN[1]}).encode()
    req = urllib.request.Request(f"{base}/api/auth/login", data=body, method="POST")
    req.add_header("Content-Type", "application/json")
    with urllib.request.urlopen(req, timeout=30) as r:
        return json.loads(r.read())["access_token"]


def _download(base: str, path: str, token: str, to: Path) -> None:
    req = urllib.request.Request(base + path)
    req.add_header("Authorization", f"Bearer {token}")
    with urllib.request.urlopen(req, timeout=300) as r, to.open("wb") as f:
        assert r.status == 200
        while chunk := r.read(1 << 16):
            f.write(chunk)


def test_a_200k_tick_parquet_export_stays_within_100_mb(tmp_path: Path):
    url = migrate(f"sqlite:///{tmp_path / 'long.db'}")
    long_id = seed_history(url, ROWS, username="long")
    short_id = seed_history(url, 2_000, username="short", seed=1)
    with serve(tmp_path, url, lifetime_s=300) as server:
        (pid,) = [p for p in descendants(server.pid) if "uvicorn" in _cmdline(p)]
        token = _login(server.base)
        # a short export first: Arrow's modules and pools are loaded before the baseline
        _download(server.base, f"/api/sessions/{short_id}/samples.parquet", token,
                  tmp_path / "short.parquet")  # fmt: skip
        before_kb = _status_kb(pid, "VmRSS")
        peak = PeakRss(pid)
        out = tmp_path / "long.parquet"
        _download(server.base, f"/api/sessions/{long_id}/samples.parquet", token, out)
        peak_kb = peak.stop()
    extra_mb = (peak_kb - before_kb) / 1024
    size_mb = out.stat().st_size / 2**20
    assert extra_mb <= BUDGET_MB, (
        f"the export of a {size_mb:.0f} MB file grew the server by {extra_mb:.0f} MB "
        f"({before_kb / 1024:.0f} -> {peak_kb / 1024:.0f} MB)"
    )
    meta = pq.ParquetFile(out).metadata
    assert meta.num_rows == ROWS and meta.num_row_groups > 1  # written a row group at a time


def _cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
    except OSError:
        return ""
