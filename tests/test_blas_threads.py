import os
import subprocess
import sys

from backend.local_server import REPO

PROBE = (
    "import os, backend.main, backend.blas_threads as b;"
    "print(b.PINNED_BEFORE_NUMPY, os.environ['OPENBLAS_NUM_THREADS'])"
)


def _probe(**env: str) -> str:
    clean = {k: v for k, v in os.environ.items() if not k.endswith("_NUM_THREADS")}
    out = subprocess.run(
        [sys.executable, "-c", PROBE],
        cwd=REPO,
        env={**clean, **env},
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    )
    return out.stdout.strip()


def test_the_server_process_pins_blas_to_one_thread_before_numpy_loads():
    assert _probe() == "True 1"


def test_an_explicit_thread_setting_wins():
    assert _probe(OPENBLAS_NUM_THREADS="2") == "True 2"
