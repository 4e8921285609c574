# exo: two commands set it up and run it — `make reproduce` and `make test`.
PYTHON ?= python3
VENV   ?= .venv
PY      = $(VENV)/bin/python
EXO     = $(VENV)/bin/exo
STAMP   = $(VENV)/.installed

.PHONY: setup test reproduce smoke bench lint clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	# torch is pinned so pip takes the CPU build (an unpinned torch pulls CUDA, several GB)
	$(PY) -m pip install --quiet "torch==2.13.0"
	$(PY) -m pip install --quiet -e ".[dev]"
	touch $(STAMP)

setup: $(STAMP)

test: $(STAMP)
	$(PY) -m pytest -q

lint: $(STAMP)
	$(VENV)/bin/ruff check exo exo_cli stages tests

reproduce: $(STAMP)
	$(EXO) simulate --config configs/paper.yaml

smoke: $(STAMP)
	$(EXO) simulate --config configs/smoke.yaml

bench: $(STAMP)
	$(EXO) bench --config configs/paper.yaml

clean:
	rm -rf artifacts
