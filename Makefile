# The README's two commands are `make demo` and `make test`; each sets itself up from a fresh clone.
VENV ?= .venv
PY := $(VENV)/bin/python
PIP := $(PY) -m pip
BUILD_LOCK := /tmp/hiviz-build.lock

.PHONY: dev build demo test test-fast bench lint lock clean

# Every dependency at the version the tests last passed with, so a release made since cannot
# break a fresh clone; `make lock` writes the file again after a dependency changes.
export PIP_CONSTRAINT := $(CURDIR)/constraints.txt

# Build backends of dependencies that come as sdists only: the build below runs without isolation,
# so they must be here (compose-go, a test dependency, builds with poetry-core).
$(VENV)/.deps: pyproject.toml Makefile constraints.txt
	python3 -m venv $(VENV)
	$(PIP) install -q -U pip
	$(PIP) install -q "scikit-build-core>=0.10" "nanobind>=2.4" poetry-core
	touch $@

# Editable install: Python sources come from the work tree; the compiled core is (re)built here,
# incrementally, in build/<tag>. The lock keeps concurrent builds from sharing the build folder.
build: $(VENV)/.deps
	flock $(BUILD_LOCK) $(PIP) install -q --no-build-isolation -e ".[test]"

dev: build

demo: build
	$(VENV)/bin/hiviz render office:6 --frames 0-23 --size 512x512 --algorithm tiling --samples 64 --filter box --window 64 -o out/demo

test: build
	$(PY) -m pytest -q

bench: build
	$(PY) bench/run_core.py

lock: build
	$(PIP) freeze --exclude-editable > constraints.txt

lint:
	$(PY) -m ruff check renderer worker api tests bench

clean:
	rm -rf build out
