# Every target creates or reuses the virtual environment .venv at the repository root.
PY ?= python3
VENV := .venv
STAMP := $(VENV)/.skinfree-installed

.PHONY: demo test test-fast bench venv clean-venv

$(STAMP): pyproject.toml
	@test -x $(VENV)/bin/python || $(PY) -m venv $(VENV)
	$(VENV)/bin/pip install -q --upgrade pip
	$(VENV)/bin/pip install -q -e '.[dev]'
	@touch $(STAMP)

venv: $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/skinfree demo

test: $(STAMP)
	$(VENV)/bin/python -m pytest -q tests

# every package's tests without the slow ones (the cloth simulator, training beyond a few steps, Blender, Chromium)
test-fast: $(STAMP)
	$(VENV)/bin/python -m pytest -q -m "not slow" tests

bench: $(STAMP)
	$(VENV)/bin/python benchmarks/run_all.py

clean-venv:
	rm -rf $(VENV)
