# The two commands of the README: `make serve` and `make test`. Both create .venv on first use,
# from requirements.lock (every package pinned and hashed), so a fresh machine runs the program
# that was tested. pyproject.toml keeps the ranges for installing the package as a library.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
PORT ?= 50051
# The hands `make serve` serves and `make train` trains (robots/<hand>/, models/<hand>/).
HANDS ?= icub shadow
LOCK := requirements.lock
# The CPU build of torch: on these machines pip finds it on local disk (pip.conf's find-links).
# Without the pin a resolver takes a multi-GB CUDA build from the index.
TORCH_PIN := torch==2.13.0+cpu

.PHONY: serve test test-slow train bench protos lock clean-venv chromium

$(VENV)/.installed: $(LOCK) pyproject.toml
	rm -rf $(VENV)
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --require-hashes --no-deps -r $(LOCK)
	# The project itself, editable, with nothing resolved beyond the lock (no build isolation:
	# setuptools comes from the lock too).
	$(PY) -m pip install --quiet --no-deps --no-build-isolation -e .
	$(PY) -m pip check
	touch $@

serve: $(VENV)/.installed
	$(PY) server.py $(addprefix --hand ,$(HANDS)) --port $(PORT)

# The default run: everything but the tests marked `slow` (the comparison report's end to end run).
test: $(VENV)/.installed
	$(PY) -m pytest -q

# The slow tests (the comparison report end to end); CI runs them after `make test`.
test-slow: $(VENV)/.installed
	$(PY) -m pytest -q -m slow

# Debian's chromium, for the viewer's browser test (tests/test_viewer.py skips without it). .ci/run
# calls this before the tests; `make test` does not install system packages. Needs root (apt).
chromium:
	test -x /usr/bin/chromium || (apt-get update && DEBIAN_FRONTEND=noninteractive apt-get install -y chromium)

train: $(VENV)/.installed
	for hand in $(HANDS); do $(PY) -m planner.train --hand $$hand || exit 1; done

bench: $(VENV)/.installed
	$(PY) -m planner.bench.speed

protos: $(VENV)/.installed
	$(PY) protos/generate.py

# Re-resolve the ranges of pyproject.toml into the lock (needs the venv for uv). Review the diff,
# run `make test test-slow`, commit both files.
lock: $(VENV)/.installed
	echo "$(TORCH_PIN)" > $(VENV)/lock-constraints.txt
	$(VENV)/bin/uv pip compile pyproject.toml --extra dev --generate-hashes --quiet \
		--find-links /opt/wheels --python-version 3.11 --python-platform x86_64-manylinux_2_28 \
		--constraint $(VENV)/lock-constraints.txt --custom-compile-command "make lock" -o $(LOCK)

clean-venv:
	rm -rf $(VENV)
