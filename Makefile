# Everything runs from the uv-managed .venv built from uv.lock.
# `make setup` needs only python3 and make: it bootstraps uv into the venv.
PYTHON ?= python3
UV_VERSION := 0.13.14
VENV := .venv
UV := $(VENV)/bin/uv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.synced

export UV_PYTHON_DOWNLOADS := never
export UV_SYSTEM_CERTS := 1
export UV_PROJECT_ENVIRONMENT := $(VENV)

.PHONY: setup demo test bench soak lint format clean

setup: $(STAMP)

$(UV):
	$(PYTHON) -m venv $(VENV)
	$(VENV)/bin/python -m pip install --quiet --disable-pip-version-check "uv==$(UV_VERSION)"

$(STAMP): $(UV) uv.lock pyproject.toml
	$(UV) sync --locked --python $(VENV)/bin/python
	@touch $(STAMP)

demo: setup
	$(VENV)/bin/manifolds demo $(DEMO_ARGS)

test: setup
	$(PY) -m pytest $(PYTEST_ARGS)

bench: setup
	$(PY) -m bench.run_all

# Not part of test or bench: 30 minutes of turns and store traffic (SOAK_ARGS="--minutes 5").
soak: setup
	$(PY) -m bench.soak $(SOAK_ARGS)

lint: setup
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

format: setup
	$(VENV)/bin/ruff check --fix .
	$(VENV)/bin/ruff format .

clean:
	rm -rf $(VENV) .pytest_cache
