"""One BLAS thread per server process, set before numpy is first imported.

The service's parallelism is its sessions (and ROGER's worker processes, which inherit the
environment). OpenBLAS threads spinning on a learner's small matrices cost several times
the CPU of the work itself on a 2-core machine (docs/benchmarks.md, bench.functions), and
every session's threads would fight for the same cores. An explicit setting in the
environment wins.
"""

from __future__ import annotations

import os
import sys

BLAS_THREAD_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")

for _var in BLAS_THREAD_VARS:
    os.environ.setdefault(_var, "1")

# Too late to matter once numpy is loaded; say so rather than pretend.
PINNED_BEFORE_NUMPY = "numpy" not in sys.modules
