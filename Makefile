# exo: two commands set it up and run it — `make reproduce` and `make test`.
PYTHON ?= python3
VENV   ?= .venv
PY      = $(VENV)/bin/python
EXO     = $(VENV)/bin/exo
STAMP   = $(VENV)/.installed

.PHONY: setup test reproduce population realistic leaning smoke pipeline bench lint clean report-check docs

# extra pip options for every install, empty by default; where pip's index would give the CUDA
# build of torch, point it at the CPU wheels:
#   make setup PIP_OPTIONS="--extra-index-url https://download.pytorch.org/whl/cpu"
PIP_OPTIONS ?=

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet $(PIP_OPTIONS) --upgrade pip
	# torch is pinned to one version; which build pip takes (CPU or CUDA) is up to the index
	$(PY) -m pip install --quiet $(PIP_OPTIONS) "torch==2.13.0"
	$(PY) -m pip install --quiet $(PIP_OPTIONS) -e ".[dev]"
	touch $(STAMP)

setup: $(STAMP)

# the suite over every core (pytest-xdist; each worker builds its own session fixtures)
test: $(STAMP)
	$(PY) -m pytest -q -n auto

lint: $(STAMP)
	$(VENV)/bin/ruff check exo exo_cli stages tests docs

# the whole pipeline; every stage reuses its cached artifact when the config is unchanged
reproduce: $(STAMP)
	$(MAKE) --no-print-directory pipeline CONFIG=configs/paper.yaml

# learned controllers for the whole adult population: sampled training data,
# DAgger rounds, then the same evaluation and report; configs/population.yaml
population: $(STAMP)
	$(EXO) gen-data --config configs/population.yaml
	$(EXO) train --config configs/population.yaml
	$(EXO) dagger --config configs/population.yaml
	$(EXO) evaluate --config configs/population.yaml
	$(EXO) report --config configs/population.yaml

# the paper's experiment in the world as it is (sensors, actuator lag, loop delay, model
# error): configs/realistic.yaml, docs/world.md
realistic: $(STAMP)
	$(MAKE) --no-print-directory pipeline CONFIG=configs/realistic.yaml

# the paper's experiment on squats that lean as people's do (COM ahead of the ankle standing):
# configs/leaning.yaml, docs/SPEC.md §7
leaning: $(STAMP)
	$(MAKE) --no-print-directory pipeline CONFIG=configs/leaning.yaml

smoke: $(STAMP)
	$(MAKE) --no-print-directory pipeline CONFIG=configs/smoke.yaml

pipeline:
	$(EXO) gen-data --config $(CONFIG)
	$(EXO) train --config $(CONFIG)
	$(EXO) evaluate --config $(CONFIG)
	$(EXO) report --config $(CONFIG)

bench: $(STAMP)
	$(EXO) bench --config configs/paper.yaml

# the README's results block and docs/results.md, from the artifacts of reproduce,
# population and realistic (a config without a report is left as it was)
docs: $(STAMP)
	$(PY) docs/make_results.py

# render the latest report.html of CONFIG in headless Chromium (Debian's `chromium`) to a
# PNG beside it, to look at the page as a reader would; installs chromium when missing
REPORT_CONFIG ?= configs/smoke.yaml
report-check: $(STAMP)
	@command -v chromium >/dev/null || (apt-get update -qq && apt-get install -y -qq chromium)
	@html=$$($(PY) -c "import sys; from exo.pipeline.load import load_config; from exo.pipeline.keys import report_folder; print(report_folder(load_config('$(REPORT_CONFIG)')) / 'report.html')") && \
	  chromium --headless --no-sandbox --disable-gpu --hide-scrollbars --window-size=1200,6000 \
	    --screenshot="$${html%.html}.png" "file://$$(realpath $$html)" 2>/dev/null && \
	  echo "rendered: $${html%.html}.png"

clean:
	rm -rf artifacts
