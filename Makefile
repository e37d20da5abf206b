# vservo: one command to set up and run the demo, one to set up and run the tests.
# `make setup` installs exactly requirements.lock (every extra) into .venv, then vservo itself (editable);
# PYTHON=/path/to/python3.12 picks the interpreter (default: one the lock covers, scripts/setup-venv.sh).
# `make lock` refreshes the lock (UPGRADE=1: newest versions pyproject.toml allows).
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
WHEELS := $(VENV)/wheelhouse
PIP    := $(PY) -m pip --disable-pip-version-check
LOCK   := requirements.lock
PYTHON ?=

.PHONY: setup lock demo test lint typecheck bench clean

setup:
	@bash scripts/setup-venv.sh '$(VENV)' '$(PYTHON)' $(LOCK)
	@$(MAKE) --no-print-directory -q $(STAMP) || $(MAKE) --no-print-directory $(STAMP)
	@bash scripts/typecheck --links-only $(VENV)/bin/mypy

# The lock's wheels for this Python and machine are downloaded (hash-checked) into $(WHEELS) first and
# installed from there; tests/test_wheel_install.py installs the built wheel's dependencies from them too,
# without the network.
$(STAMP): pyproject.toml $(LOCK) Makefile
	bash scripts/ensure-system-libs.sh $(PY)
	rm -rf $(WHEELS)
	$(PIP) download --quiet --require-hashes --only-binary :all: --no-deps -r $(LOCK) -d $(WHEELS)
	$(PIP) install --quiet --require-hashes --only-binary :all: --no-index --find-links $(WHEELS) -r $(LOCK)
	$(PIP) install --quiet --no-deps --no-build-isolation -e .
	touch $(STAMP)

lock:
	test -x $(PY) || $(or $(PYTHON),python3) -m venv $(VENV)
	bash scripts/lock.sh $(PY) $(UPGRADE)

demo: setup
	$(VENV)/bin/vservo run --config config/sim.yaml

lint: setup
	$(VENV)/bin/ruff check .

# mypy cannot follow the editable install's import hook (pyproject.toml maps servo/ to vservo.servo):
# scripts/typecheck points it at a tree of links laid out as the installed package.
typecheck: setup
	bash scripts/typecheck $(VENV)/bin/mypy

test: setup lint typecheck
	$(PY) -m pytest -q tests

bench: setup
	$(VENV)/bin/vservo bench scenarios

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache .ruff_cache
