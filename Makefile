# flsight: two commands, `make demo` and `make test`; both set everything up first.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed-stamp

.PHONY: install demo test test-slow test-fast test-py310 bench lint clean

install: $(STAMP)

$(STAMP): pyproject.toml
	@test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e '.[test]'
	@touch $(STAMP)

demo: install
	$(BIN)/flsight demo --out out/demo

# the suite without the slow suites (fault, overload, fuzz at full size, link cuts): under 10 min on 2 cores
test: install
	$(BIN)/python -m pytest -m "not slow" --durations=15

# the slow suites (CI runs them after `make test`)
test-slow: install
	$(BIN)/python -m pytest -m slow --durations=10

test-fast: install
	$(BIN)/python -m pytest -m "not integration and not slow"

# the unit tests on Python 3.10 (ROS 2 Humble's and JetPack 6's), in a venv of their own: PY310 names the
# interpreter, else pyenv's newest 3.10, else python3.10 on the PATH (a pyenv shim there may not run)
PY310 ?= $(shell ls -d $${PYENV_ROOT:-$$HOME/.pyenv}/versions/3.10.*/bin/python 2>/dev/null | sort -V | tail -n 1 | grep . || command -v python3.10 2>/dev/null)
VENV310 := .venv310

test-py310:
	@test -n "$(PY310)" || { echo "no Python 3.10 interpreter (set PY310=/path/to/python3.10)"; exit 1; }
	@test -x $(VENV310)/bin/python || $(PY310) -m venv $(VENV310)
	$(VENV310)/bin/python --version
	$(VENV310)/bin/python -m pip install -q --upgrade pip
	$(VENV310)/bin/python -m pip install -q -e '.[test]'
	$(VENV310)/bin/python -m pytest -m "not integration and not slow" -p no:cacheprovider

bench: install
	$(BIN)/python bench/run_all.py

lint: install
	$(BIN)/ruff check schemas services tests bench

clean:
	rm -rf out .pytest_cache .hypothesis
