# The two commands of the README: `make serve` and `make test`. Both create .venv on first use.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
PORT ?= 50051
# Override with any build in the pyproject range, e.g. make TORCH="torch==2.9.1" test
TORCH ?= torch==2.13.0

.PHONY: serve test train bench protos clean-venv

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	# The CPU build first: on these machines torch==2.13.0 is a local wheel; without it pip
	# would resolve `torch` to a multi-GB CUDA build.
	$(PY) -m pip install --quiet "$(TORCH)"
	$(PY) -m pip install --quiet -e ".[dev]"
	touch $@

serve: $(VENV)/.installed
	$(PY) server.py --hand icub --port $(PORT)

test: $(VENV)/.installed
	$(PY) -m pytest -q

train: $(VENV)/.installed
	$(PY) -m planner.train --hand icub

bench: $(VENV)/.installed
	$(PY) -m planner.bench.speed

protos: $(VENV)/.installed
	$(PY) protos/generate.py

clean-venv:
	rm -rf $(VENV)
