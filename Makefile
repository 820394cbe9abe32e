# make setup is idempotent: it reinstalls only when the lock or pyproject.toml changed.
# make lock re-resolves requirements.lock from pyproject.toml (commit the result).
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: setup lock demo test lint clean

setup: $(STAMP)

$(STAMP): pyproject.toml requirements.lock
	@bash scripts/setup.sh
	@touch $(STAMP)

lock: setup
	$(VENV)/bin/uv pip compile pyproject.toml requirements/tools.in --extra dev --universal \
	  --python-version 3.11 --generate-hashes --upgrade -q -o requirements.lock

demo: setup
	$(PY) -m coda.demo

test: setup
	$(PY) -m pytest -q tests

lint: setup
	$(VENV)/bin/ruff check .

clean:
	rm -rf $(VENV) .pytest_cache
