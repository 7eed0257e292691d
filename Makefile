# principal-strips: every target that needs Python bootstraps .venv itself.
SHELL := /bin/bash
PY ?= python3
VENV := .venv
PYTHON := $(VENV)/bin/python
STAMP := $(VENV)/.installed
CONFIG ?= hood.yaml
OUT ?=
Q ?=

UNTIL ?=
SCAN ?=
SCALE ?=

JOB ?=
PORT ?=
USB ?=
SHEET ?=
ALL ?=
FROM ?=
DRY_RUN ?=
MACHINE ?=

.PHONY: help setup fabricate test bench clean libusb scan-check scans models cut devices

help:  ## list the targets
	@grep -E '^[a-z-]+:.*## ' $(MAKEFILE_LIST) | sed -E 's/:.*## /\t/' | expand -t 14

setup: $(STAMP) libusb  ## create .venv and install the project (idempotent)

$(STAMP): pyproject.toml
	@test -x $(PYTHON) || $(PY) -m venv $(VENV)
	@$(PYTHON) -m pip install -q --disable-pip-version-check --upgrade pip 2>&1 | grep -v '^WARNING: Location' || true
	@$(PYTHON) -m pip install -q --disable-pip-version-check -e '.[dev]' 2>&1 | grep -v '^WARNING: Location' || true
	@$(PYTHON) -c 'import pipeline, numpy, scipy, pydantic, yaml' || { echo "setup: installing the project into $(VENV) failed" >&2; exit 1; }
	@touch $(STAMP)

libusb:  ## the system library libusb-1.0 (pyusb and open3d load it)
	@bash tools/ensure_libusb.sh

fabricate: setup  ## run the pipeline: make fabricate CONFIG=hood.yaml [OUT=dir] [Q=1] [UNTIL=net]
	@$(PYTHON) -m pipeline.cli fabricate "$(CONFIG)" $(if $(OUT),--out "$(OUT)") $(if $(Q),-q) $(if $(UNTIL),--until $(UNTIL))

scan-check: setup  ## E_D of a scan: make scan-check CONFIG=hood.yaml SCAN=scans/hood.ply [OUT=dir] [SCALE=1000]
	@test -n "$(SCAN)" || { echo "scan-check: give SCAN=path/to/scan.ply" >&2; exit 2; }
	@$(PYTHON) -m pipeline.cli scan-check "$(CONFIG)" "$(SCAN)" $(if $(OUT),--out "$(OUT)") $(if $(SCALE),--scale $(SCALE)) $(if $(Q),-q)

scans: setup  ## regenerate the sample scans in scans/ (from out/hood/assembled.ply when present)
	@$(PYTHON) -m pipeline.scan_samples

models: setup  ## regenerate configs/surfaces/*.json and previews in out/models/
	@$(PYTHON) tools/make_surface_models.py --preview out/models

cut: setup  ## stream a job: make cut JOB=out/hood PORT=/dev/ttyUSB0|USB=vid:pid [SHEET=n|ALL=1] [FROM=n] [DRY_RUN=1]
	@test -n "$(JOB)" || { echo "cut: give JOB=out/<config> (a job folder) or one sheet's file" >&2; exit 2; }
	@$(PYTHON) -m machines.jobs cut "$(JOB)" $(if $(PORT),--port "$(PORT)") $(if $(USB),--usb "$(USB)") $(if $(SHEET),--sheet $(SHEET)) $(if $(ALL),--all) $(if $(FROM),--from $(FROM)) $(if $(DRY_RUN),--dry-run) $(if $(MACHINE),--machine "$(MACHINE)")

devices: setup  ## list serial ports and connected USB cutters
	@$(PYTHON) -m machines.jobs devices

test: setup  ## the whole test suite
	@$(PYTHON) -m pytest -q

bench: setup  ## benchmarks against baselines; writes out/bench.json
	@$(PYTHON) -m bench.run

clean:  ## remove outputs and caches (keeps .venv)
	rm -rf out .pytest_cache
	find . -name __pycache__ -type d -prune -not -path './.venv/*' -exec rm -rf {} +
