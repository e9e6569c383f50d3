"""CPU time and memory of a process and everything under it (Linux ``/proc``), for the
benchmarks that run a server in a subprocess: the uvicorn process and its learner worker
processes are all descendants of the ``timeout`` wrapper that ``backend.local_server`` starts.

Memory is given two ways: RSS summed over the processes (what ``ps`` shows; shared pages
such as numpy's libraries count once per process, so it overstates the total when there
are worker processes) and PSS (proportional set size, ``/proc/PID/smaps_rollup``: each
shared page split between the processes that map it, so the sum is the real footprint).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

_TICK = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100


def descendants(pid: int) -> list[int]:
    """Every live descendant of ``pid`` (children, their children, ...)."""
    out, todo = [], [pid]
    while todo:
        kids = _children(todo.pop())
        out.extend(kids)
        todo.extend(kids)
    return out


def _children(pid: int) -> list[int]:
    """``pid``'s live children. Each thread lists the children it started (a learner
    process is spawned from a worker thread of the server, not its main thread), so every
    thread's list is read."""
    kids: list[int] = []
    for task in Path(f"/proc/{pid}/task").glob("*"):
        try:
            kids += [int(k) for k in (task / "children").read_text().split()]
        except OSError:
            continue
    return kids


def cpu_seconds(pids: list[int]) -> float | None:
    """User + system CPU seconds used so far by ``pids`` (None if none could be read).
    A process that exited between two readings takes its CPU time with it, so differences
    are meaningful over windows in which the processes live."""
    total, seen = 0.0, False
    for p in pids:
        try:
            fields = Path(f"/proc/{p}/stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        total += (int(fields[11]) + int(fields[12])) / _TICK  # utime, stime
        seen = True
    return total if seen else None


@dataclass(frozen=True)
class TreeMemory:
    """Memory of a set of processes, in bytes (``pss`` None where smaps is unreadable)."""

    processes: int
    rss: int
    pss: int | None

    @property
    def rss_mb(self) -> float:
        return self.rss / 2**20

    @property
    def pss_mb(self) -> float | None:
        return None if self.pss is None else self.pss / 2**20


def _kib(text: str, key: str) -> int | None:
    for line in text.splitlines():
        if line.startswith(key):
            return int(line.split()[1]) * 1024
    return None


def memory(pids: list[int]) -> TreeMemory:
    """RSS and PSS summed over ``pids`` (processes that have gone are skipped)."""
    n, rss, pss, pss_ok = 0, 0, 0, True
    for p in pids:
        try:
            status = Path(f"/proc/{p}/status").read_text()
        except OSError:
            continue
        r = _kib(status, "VmRSS:")
        if r is None:  # a zombie has no memory left
            continue
        n += 1
        rss += r
        try:
            q = _kib(Path(f"/proc/{p}/smaps_rollup").read_text(), "Pss:")
        except OSError:
            q = None
        if q is None:
            pss_ok = False
        else:
            pss += q
    return TreeMemory(n, rss, pss if pss_ok else None)


def tree_cpu_seconds(pid: int) -> float | None:
    """CPU seconds of ``pid``'s descendants (the server and its learner processes)."""
    return cpu_seconds(descendants(pid))


def tree_memory(pid: int) -> TreeMemory:
    """Memory of ``pid``'s descendants (the server and its learner processes)."""
    return memory(descendants(pid))


def _kind(pid: int, parent_kind: str | None) -> str:
    """What a process of a server tree is: ``nginx``, ``api`` / ``sessions`` (an app
    process by its ``RGAME_ROLE``; ``all`` counts as ``sessions``), ``learner`` (a worker
    process under an app process) or ``other`` (``timeout``, the launcher)."""
    try:
        cmd = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ")
    except OSError:
        return "other"
    if b"nginx" in cmd and b"backend.cluster" not in cmd:
        return "nginx"
    if parent_kind in ("api", "sessions"):
        return "learner"
    if b"uvicorn" in cmd and b"timeout" not in cmd.split(b" ", 1)[0]:
        try:
            env = Path(f"/proc/{pid}/environ").read_bytes().split(b"\0")
        except OSError:
            env = []
        role = next((e.split(b"=", 1)[1] for e in env if e.startswith(b"RGAME_ROLE=")), b"all")
        return "api" if role == b"api" else "sessions"
    return parent_kind if parent_kind in ("nginx", "learner") else "other"


def tree_cpu_by_kind(pid: int) -> dict[str, float]:
    """CPU seconds so far of ``pid``'s descendants, summed by :func:`_kind`."""
    out: dict[str, float] = {}
    todo: list[tuple[int, str | None]] = [(pid, None)]
    while todo:
        p, parent = todo.pop()
        for k in _children(p):
            kind = _kind(k, parent)
            out[kind] = out.get(kind, 0.0) + (cpu_seconds([k]) or 0.0)
            todo.append((k, kind))
    return out
