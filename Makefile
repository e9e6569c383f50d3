# Two commands on a fresh machine: `make run` and `make test`.
VENV    := .venv
PY      := $(VENV)/bin/python
STAMP   := $(VENV)/.installed
HOST    ?= 127.0.0.1
PORT    ?= 8000

FRONTEND     := frontend
NODE_STAMP   := $(FRONTEND)/node_modules/.installed
FRONTEND_SRC := $(shell find $(FRONTEND)/src -type f 2>/dev/null) \
	$(FRONTEND)/index.html $(FRONTEND)/vite.config.ts $(FRONTEND)/tsconfig.json
DIST         := $(FRONTEND)/dist/index.html

.PHONY: install run run-sharded test test-fast lint bench clean frontend screenshots report lerobot-venv

$(STAMP): pyproject.toml
	test -x $(PY) || python3 -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

install: $(STAMP)

# The interpreter of the LeRobot load test (tests/test_study_lerobot_load.py): the standalone
# lerobot-dataset 0.4.4 with the torch and torchvision it imports (undeclared), apart from
# .venv because it pins numpy below 2.3. About 6.5 GB: PyPI's torch brings CUDA libraries.
LEROBOT_VENV  := .venv-lerobot
LEROBOT_STAMP := $(LEROBOT_VENV)/.installed
$(LEROBOT_STAMP): pyproject.toml
	test -x $(LEROBOT_VENV)/bin/python || python3 -m venv $(LEROBOT_VENV)
	$(LEROBOT_VENV)/bin/python -m pip install --quiet --upgrade pip
	$(LEROBOT_VENV)/bin/python -m pip install --quiet '.[lerobot-test]'
	touch $@

lerobot-venv: $(LEROBOT_STAMP)

# npm ci whenever the lock file is newer than the installed node_modules.
$(NODE_STAMP): $(FRONTEND)/package.json $(FRONTEND)/package-lock.json
	cd $(FRONTEND) && npm ci --no-audit --no-fund
	touch $@

$(DIST): $(NODE_STAMP) $(FRONTEND_SRC)
	cd $(FRONTEND) && npm run build

frontend: $(DIST)

run: install frontend
	$(PY) -m alembic upgrade head
	HOST=$(HOST) PORT=$(PORT) $(PY) -m backend

# The sharded service on one machine: a session process per core (SHARDS), an API-only
# process and nginx on HOST:PORT (backend/cluster.py, docs/scaling.md); Ctrl-C stops all.
SHARDS ?= $(shell nproc 2>/dev/null || echo 2)
run-sharded: install frontend
	scripts/ensure_proxy.sh
	HOST=$(HOST) PORT=$(PORT) $(PY) -m backend.cluster --shards $(SHARDS)

# pytest exits 5 when it collects nothing; that is not a failure of the suite.
# One BLAS thread for the in-process learner tests, as the server pins itself
# (backend/blas_threads.py): on 2 cores, spinning BLAS threads only fight the servers and
# browsers the suite starts.
test: install frontend lerobot-venv
	$(PY) -m ruff check backend research bench tests scripts
	scripts/ensure_postgres.sh
	scripts/ensure_proxy.sh
	scripts/ensure_chromium.sh
	cd $(FRONTEND) && npm test
	OPENBLAS_NUM_THREADS=1 OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 $(PY) -m pytest -q || [ $$? -eq 5 ]

# The quick lane while working: unit and in-process tests, no browser, PostgreSQL, server
# processes or slow runs (markers set by tests/conftest.py), in two pytest-xdist workers
# (a test waiting on the session clock leaves its core to the other worker); under 90 s
# on 2 cores. The whole suite (make test) stays in one process: its servers, browsers and
# timings expect the machine to themselves.
test-fast: install
	OPENBLAS_NUM_THREADS=1 OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 $(PY) -m pytest -q \
		-n 2 --dist worksteal \
		-m "not browser and not postgres and not server and not slow" || [ $$? -eq 5 ]

lint: install
	$(PY) -m ruff check backend research bench tests scripts
	$(PY) -m ruff format --check backend research bench tests scripts

bench: install
	$(PY) -m bench.sim_speed
	$(PY) -m bench.learners
	$(PY) -m bench.functions

# docs/img/play.png, dashboard.png, play_phone.png and play_touch_*.png, taken by the
# browser tests in real Chromium.
screenshots: install frontend
	scripts/ensure_chromium.sh
	RGAME_SCREENSHOTS=docs/img $(PY) -m pytest -q tests/test_browser.py tests/test_browser_touch.py \
		tests/test_browser_study.py

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache

# docs/results.md and docs/benchmarks.md from the recorded bench results (docs/data/*.json;
# record one with: python scripts/bench_record.py NAME -- python -m bench.NAME --json).
report: install
	$(PY) scripts/report.py
