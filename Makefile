# Entry points: `make demo` (the full demonstration), `make test` (the default suite, a few
# minutes on 2 cores), `make test-slow` (the slow remainder) and `make test-all` (both).
# All create .venv and install the project from its own files first.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
# pytest-xdist workers: most tests wait on flights paced in real time (fakes at their time scales,
# SITL), so five share two cores well. On a fresh clone of this 2-core machine (2026-12-24): five
# 355 and 374 s of pytest's time; six 330 and 340 s, but in the full CI runs after them one
# timing-bound fake flight failed (a fake defect, fixed) and then, with the fixed fake (it now loses
# the time of a late loop, as ArduPilot's SITL does, instead of catching it up at once), six took
# 405 s. Plans are paced on the vehicle's clock. `make test WORKERS=0` runs everything in one process.
WORKERS ?= 5
# the slow suite's flights are timing-bound (SITL, the browser, 10-minute tracking flights): on four
# workers a different one failed in each of two full runs, and on this AMD EPYC machine (2026-12-24)
# PX4 SIH's own clock stalled 0.44-0.53 s in all four attempts of its 10-minute flight (932 s, failed);
# three leave them room (1040 s, green)
SLOW_WORKERS ?= 3
# Byte-code caching on for the tests, whatever the environment says: with PYTHONDONTWRITEBYTECODE
# every pytest worker rewrites ~500 modules' asserts, and every fake, vehicle process and
# `gcs` subprocess recompiles the project, at each start (5 s of CPU per pytest process).
unexport PYTHONDONTWRITEBYTECODE
XDIST := -n $(WORKERS) --dist loadgroup --no-loadscope-reorder
SLOW_XDIST := -n $(SLOW_WORKERS) --dist loadgroup --no-loadscope-reorder

.PHONY: install demo test test-slow test-all lint typecheck

# pip compiles the byte-code of what it installs on one core (37 s of the 71 s install on this 2-core
# machine); compileall does the same files on every core (21 s), before any test process needs them.
# The project's own modules too: on a fresh clone the five pytest workers would each compile them at
# once as they collect (importing gcs.api, gcs.flight and planner.planning: 4.3 s of CPU cold, 3.0 warm).
$(BIN)/gcs: pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet --no-compile -e '.[dev]'
	$(BIN)/python -m compileall -q -j 0 "$$($(BIN)/python -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')"
	$(BIN)/python -m compileall -q -j 0 gcs planner estimator sitl_fixtures
	touch $(BIN)/gcs

install: $(BIN)/gcs

demo: install
	$(BIN)/gcs demo

lint: install
	$(BIN)/ruff check .

# mypy with the [tool.mypy] settings of pyproject.toml (strict for estimator, planner, sitl_fixtures)
typecheck: install
	$(BIN)/mypy

# ruff, then every test not marked slow: one real-SITL flight per autopilot, the PostgreSQL
# half of the service tests where the database matters. (mypy is `make typecheck`; CI runs both.)
test: install
	$(BIN)/ruff check .
	$(BIN)/pytest -m "not slow" $(XDIST)

# the tests marked slow: the rest of the real-SITL matrix, the browser, the PostgreSQL half
# of the other service tests.
test-slow: install
	$(BIN)/pytest -m slow $(SLOW_XDIST)

test-all: install
	$(BIN)/ruff check .
	$(BIN)/mypy
	$(BIN)/pytest $(XDIST)
