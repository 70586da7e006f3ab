# EPEC Ground: the two commands a fresh machine needs are `make demo` and `make test`.
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed-stamp

.PHONY: demo test test-stress test-pg test-random lint bench bench-refresh bench-stale mutants clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	@echo "compiling the ring detector's kernels (numba, once per install)"
	$(BIN)/python -c "from epec_ground.fiducial import warm_up; warm_up()"
	touch $(STAMP)

## make test: ruff check, then the whole pytest suite, one worker per core (pytest-xdist;
## a test file stays on one worker, so its module fixtures are built once there, and the tests
## of a shared session fixture (tests/conftest.py SHARED_SESSION_FIXTURES) share a worker;
## the detector's kernels were compiled by the install step, so workers do not race to)
test: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/python -m pytest -n auto --dist loadgroup

## make test-stress: the repetitions left out of make test (races run many rounds, Monte Carlo
## at full size: tests marked stress)
test-stress: $(STAMP)
	$(BIN)/python -m pytest -m stress

## make test-pg: the suite with a throw-away PostgreSQL server (scripts/pg-test-server), so
## the history tests run on both backends (as .ci/run does)
test-pg: $(STAMP)
	scripts/pg-test-server run $(MAKE) test

## make test-random: the suite with fresh hypothesis examples (local bug hunting, not CI)
test-random: $(STAMP)
	HYPOTHESIS_PROFILE=random $(BIN)/python -m pytest tests --hypothesis-show-statistics

lint: $(STAMP)
	$(BIN)/ruff check .

## make demo: the whole loop on the embedded synthetic rover
demo: $(STAMP)
	$(BIN)/python -m epec_ground.demo --workdir demo-out

## make bench: regenerate every section of docs/benchmarks.md, each by its own "Regenerate:"
## command (each script alone only prints, unless --write); make bench-refresh: only the
## sections make bench-stale lists
bench: $(STAMP)
	$(BIN)/python benchmarks/run_all.py

bench-refresh: $(STAMP)
	$(BIN)/python benchmarks/run_all.py --stale

## make bench-stale: the docs/benchmarks.md sections whose measured code changed since the
## commit each records (git log of the files its benchmark measures); needs git, not .venv
bench-stale:
	$(PYTHON) benchmarks/stale.py

## make mutants: hand-written mutants of the checks and the command arithmetic against the
## tests that should kill them (not part of make test; writes its docs/benchmarks.md section)
mutants: $(STAMP)
	$(BIN)/python benchmarks/mutants.py --write

clean:
	rm -rf demo-out epec-out .pytest_cache
