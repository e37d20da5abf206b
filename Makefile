# vservo: one command to set up and run the demo, one to set up and run the tests.
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: setup demo test lint bench clean

setup: $(STAMP)

$(STAMP): pyproject.toml
	bash scripts/ensure-system-libs.sh
	test -x $(PY) || python3 -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[oak,sim,plots,dev]'
	touch $(STAMP)

demo: setup
	$(VENV)/bin/vservo run --config config/sim.yaml

lint: setup
	$(VENV)/bin/ruff check .

test: setup lint
	$(PY) -m pytest -q tests

bench: setup
	$(VENV)/bin/vservo bench scenarios

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache .ruff_cache
