# reach_ca: developer entry points. Every target that runs Python first makes sure .venv exists
# (tools/bootstrap.sh, rerun when setup.py or the script changes). Works under `make -j`, `-s`,
# `-k`, `-e`, `-R`, `--warn-undefined-variables` and with CI=true.

SHELL := /bin/bash
.SHELLFLAGS := -eu -o pipefail -c
.DEFAULT_GOAL := help
.SUFFIXES:
.DELETE_ON_ERROR:

VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.bootstrap-stamp
BENCHES := $(sort $(wildcard bench/*.py))
SCENARIO ?= config/scenarios/realistic_head_on.yaml

# Keep DDS discovery on this machine unless the caller chose otherwise (tests always local).
ROS_AUTOMATIC_DISCOVERY_RANGE ?= LOCALHOST
export ROS_AUTOMATIC_DISCOVERY_RANGE
# No display is needed for plots.
MPLBACKEND ?= Agg
export MPLBACKEND
# Children (pip builds, colcon, the tests) must not inherit make's job server or flags.
unexport MAKEFLAGS MFLAGS MAKELEVEL

.PHONY: help venv test test-fast demo fleet-demo bench campaign clean distclean

help:
	@echo 'make venv       create/refresh $(VENV) (tools/bootstrap.sh)'
	@echo 'make test       run the test suite'
	@echo 'make test-fast  the fast subset: no DDS, nothing slow (-m "not dds and not slow")'
	@echo 'make demo       fly $(SCENARIO) over DDS into out/demo (a scenario or a fleet file)'
	@echo 'make fleet-demo fly $(FLEET) over DDS into out/fleet-demo (FLEET_ARGS=...: docs/fleet.md)'
	@echo 'make bench      run every bench/*.py'
	@echo 'make campaign   run the encounter campaign into out/campaign (CAMPAIGN_ARGS=...: docs/campaign.md)'
	@echo 'make clean      remove build, install, log, out and caches (keeps $(VENV))'
	@echo 'make distclean  clean, and remove $(VENV) too'

venv: $(STAMP)

$(STAMP): setup.py tools/bootstrap.sh
	VENV='$(VENV)' bash tools/bootstrap.sh
	@touch '$@'

test: $(STAMP)
	ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST $(PY) -m pytest -q -p no:cacheprovider test

# The markers are registered in setup.cfg: ros, dds (talks over DDS), slow (over about 15 s).
test-fast: $(STAMP)
	ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST $(PY) -m pytest -q -p no:cacheprovider -m 'not dds and not slow' test

demo: $(STAMP)
	$(VENV)/bin/reach-ca demo $(SCENARIO) --out out/demo

# The fleet over DDS: sim + one avoider and one mpc process per vehicle (docs/fleet.md), e.g.
# FLEET=config/fleets/swap_8.yaml FLEET_ARGS='--real-time-factor 0.2 --runs 3'.
FLEET ?= config/fleets/swap_4.yaml
FLEET_ARGS ?=
fleet-demo: $(STAMP)
	$(VENV)/bin/reach-ca demo $(FLEET) --out out/fleet-demo $(FLEET_ARGS)

bench: $(STAMP)
	@failed=(); \
	for f in $(BENCHES); do \
	    echo "== $$f"; \
	    $(PY) "$$f" || failed+=("$$f"); \
	done; \
	if [ -z '$(BENCHES)' ]; then echo 'no bench/*.py found'; fi; \
	if [ $${#failed[@]} -ne 0 ]; then echo "failed: $${failed[*]}" >&2; exit 1; fi

# Extra `reach-ca campaign` options (docs/campaign.md), e.g. CAMPAIGN_ARGS='--resume out/campaign',
# '--overwrite', '--workers 4', '--scheduler tcp://HOST:8786', '--encounters 3000'.
CAMPAIGN_ARGS ?=
campaign: $(STAMP)
	$(VENV)/bin/reach-ca campaign --out out/campaign $(CAMPAIGN_ARGS)

clean:
	rm -rf build install log out .pytest_cache .hypothesis *.egg-info
	find . -path './$(VENV)' -prune -o -name __pycache__ -type d -prune -exec rm -rf {} +

distclean: clean
	rm -rf '$(VENV)'
