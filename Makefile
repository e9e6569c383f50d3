# Two commands on a fresh machine: `make run` and `make test`.
VENV    := .venv
PY      := $(VENV)/bin/python
STAMP   := $(VENV)/.installed
HOST    ?= 127.0.0.1
PORT    ?= 8000

.PHONY: install run test lint bench clean

$(STAMP): pyproject.toml
	test -x $(PY) || python3 -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

install: $(STAMP)

run: install
	$(PY) -m alembic upgrade head
	HOST=$(HOST) PORT=$(PORT) $(PY) -m backend

# pytest exits 5 when it collects nothing; that is not a failure of the suite.
test: install
	$(PY) -m ruff check backend bench tests
	scripts/ensure_postgres.sh
	$(PY) -m pytest -q || [ $$? -eq 5 ]

lint: install
	$(PY) -m ruff check backend bench tests
	$(PY) -m ruff format --check backend bench tests

bench: install
	$(PY) -m bench.sim_speed
	$(PY) -m bench.learners
	$(PY) -m bench.functions

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache
