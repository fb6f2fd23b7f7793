# One-command set-up: every target creates .venv and installs what it needs on first use.
# torch 2.13.0 (CPU wheel) is installed first so the project's torch range never pulls a CUDA build.
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.airgnn-installed

.PHONY: demo test test-all lint bench clean-venv

$(STAMP): pyproject.toml
	test -x $(PY) || python3 -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet torch==2.13.0
	$(PY) -m pip install --quiet -e '.[test]'
	$(PY) -m compileall -q airgnn_mesh node_agent channel_emulator > /dev/null  # PYTHONDONTWRITEBYTECODE=1 here: cache once
	touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/airgnn-mesh demo

test: $(STAMP)
	$(VENV)/bin/pytest -q

# formatter, linter and the layering contracts of pyproject.toml ([tool.importlinter])
lint: $(STAMP)
	$(VENV)/bin/ruff format --check .
	$(VENV)/bin/ruff check .
	$(VENV)/bin/lint-imports

test-all: $(STAMP)
	$(VENV)/bin/pytest -q -m ''

bench: $(STAMP)
	$(VENV)/bin/airgnn-mesh bench train

clean-venv:
	rm -rf $(VENV)
