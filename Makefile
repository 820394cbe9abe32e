# make setup is idempotent: it reinstalls only when the lock or pyproject.toml changed.
# make lock re-resolves requirements.lock (and the image's requirements.runtime.lock, the same
# pins without the dev tools) from pyproject.toml; commit the result.
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: setup lock wheelhouse demo test lint clean

setup: $(STAMP)

$(STAMP): pyproject.toml requirements.lock
	@bash scripts/setup.sh
	@touch $(STAMP)

lock: setup
	$(VENV)/bin/uv pip compile pyproject.toml requirements/tools.in --extra dev --universal \
	  --python-version 3.11 --generate-hashes --upgrade -q -o requirements.lock
	$(VENV)/bin/uv pip compile pyproject.toml requirements/runtime.in --universal \
	  --python-version 3.11 --generate-hashes -c requirements.lock -q -o requirements.runtime.lock

# The runtime lock's wheels, for building the image where no registry is reachable.
wheelhouse: setup
	$(PY) -m pip download --quiet --require-hashes --only-binary=:all: \
	  -r requirements.runtime.lock -d wheelhouse

demo: setup
	$(PY) -m coda.demo

test: setup
	$(PY) -m pytest -q --durations=15 tests

lint: setup
	$(VENV)/bin/ruff check .

clean:
	rm -rf $(VENV) .pytest_cache
