# exo_afoftsmc developer entry points (GNU make). CI runs `make test` (see .ci/run).
#
#   make venv    create .venv (Python 3.11) and `pip install -e '.[test,opensim]'` into it
#   make test    run the whole test suite (fails on any failure, and when no test is collected)
#   make demo    the main job: offline table, then the ROS closed loop of each controller, recorded and analysed
#   make bench   run bench/run.py when it exists
#   make clean   remove build outputs and caches (keeps .venv); `make distclean` removes .venv too

SHELL := /bin/bash
.SHELLFLAGS := -eu -o pipefail -c
.DEFAULT_GOAL := test
.DELETE_ON_ERROR:

VENV := $(CURDIR)/.venv
PY := $(VENV)/bin/python
# Written after a successful install; older than any of its prerequisites means reinstall.
STAMP := $(VENV)/.exo_afoftsmc-installed
# Data files (package.xml, config, the ament marker) are copied into .venv even by an editable
# install, so a change to any of them re-runs the install.
STAMP_DEPS := setup.py setup.cfg package.xml resource/exo_afoftsmc $(wildcard config/*.yaml config/*.xml config/cases/*.yaml config/views/*)

# Environment for every target and everything it runs. The venv is an ament prefix (it holds
# share/ament_index/... and lib/exo_afoftsmc/ after the install). ROS_DOMAIN_ID and the ROS
# discovery settings (ROS_AUTOMATIC_DISCOVERY_RANGE, ROS_STATIC_PEERS) are left alone on purpose:
# the tests isolate themselves (test/conftest.py, test/integration/helpers.py: a domain of their
# own, discovery on localhost), `make demo` runs exo_experiment --isolated, bench/ sets its own,
# and anything else uses the user's settings (docs/deployment.md).
ifeq ($(filter $(VENV),$(subst :, ,$(AMENT_PREFIX_PATH))),)
export AMENT_PREFIX_PATH := $(VENV)$(if $(AMENT_PREFIX_PATH),:$(AMENT_PREFIX_PATH))
else
export AMENT_PREFIX_PATH
endif
export PYTHONUNBUFFERED := 1

# Prints the path of the first interpreter that is Python 3.11: $(PYTHON) if given, then
# python3.11, then python3. Fails when there is none.
find_python311 = for p in $(PYTHON) python3.11 python3; do \
	  if command -v "$$p" >/dev/null 2>&1 && \
	     [ "$$("$$p" -c 'import sys; print("%d.%d" % sys.version_info[:2])' 2>/dev/null)" = 3.11 ]; \
	  then command -v "$$p"; exit 0; fi; \
	done; exit 1

.PHONY: venv test demo bench clean distclean

venv: $(STAMP)

# --use-pep517 makes pip do a PEP 660 editable install (console scripts in .venv/bin, data files
# in .venv/share and .venv/lib/exo_afoftsmc) even when the `wheel` package is present, in which case
# pip would otherwise fall back to `setup.py develop`, which installs no data files and, obeying
# setup.cfg's [develop] script_dir, puts the console scripts in .venv/lib/exo_afoftsmc only.
$(STAMP): $(STAMP_DEPS)
	@if [ ! -x "$(PY)" ]; then \
	  py=$$($(find_python311)) || { \
	    echo "make venv: Python 3.11 not found (tried $(strip $(PYTHON) python3.11 python3));" \
	         "install it or run 'make venv PYTHON=/path/to/python3.11'" >&2; exit 1; }; \
	  echo "make venv: creating $(VENV) with $$py"; \
	  "$$py" -m venv "$(VENV)"; \
	fi
	@"$(PY)" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 11))' || { \
	  echo "make venv: $(VENV) is not a Python 3.11 venv; run 'make distclean' and retry" >&2; \
	  exit 1; }
	"$(PY)" -m pip install --disable-pip-version-check --progress-bar off \
	  --use-pep517 -e '.[test,opensim]'
	@# Keep colcon (which crawls the repo with --base-paths .) out of run outputs and setuptools'
	@# build dir; both are git-ignored. .venv is skipped by colcon as a hidden directory.
	@mkdir -p bags build && touch bags/COLCON_IGNORE build/COLCON_IGNORE
	@touch "$@"

test: venv
	@rc=0; "$(PY)" -m pytest -q test $(PYTEST_ARGS) || rc=$$?; \
	if [ $$rc -eq 5 ]; then echo "make test: pytest collected no tests" >&2; fi; \
	exit $$rc

# The main job: the offline table for the three standard cases, then the full ROS closed loop
# (recorder, reference, controller, plant as separate processes) for each controller on the
# paper-like case, recorded to bags/demo/<controller>_<case>/ and analysed into bags/demo/report.md,
# then AFOFTSMC through the scripted therapy session (bags/demo/session/, metrics per mode).
DEMO_CASE ?= mismatch_offset
demo: venv
	"$(VENV)/bin/exo_offline" --case all
	rm -rf bags/demo
	"$(VENV)/bin/exo_experiment" --compare afoftsmc csmc ftsmc --case $(DEMO_CASE) \
	  --output bags/demo --isolated $(DEMO_ARGS)
	"$(VENV)/bin/exo_experiment" --controller afoftsmc --case session \
	  --output bags/demo/session --isolated $(DEMO_ARGS)
	@echo "make demo: reports in bags/demo/report.md and bags/demo/session/report.md (per mode; figures beside them)"

bench: venv
	@if [ -f bench/run.py ]; then "$(PY)" bench/run.py $(BENCH_ARGS); \
	else echo "make bench: bench/run.py does not exist yet; nothing to run"; fi

clean:
	rm -rf build install log .pytest_cache ./*.egg-info
	find . \( -path ./.venv -o -path ./.git \) -prune -o -type d -name __pycache__ -exec rm -rf {} +

distclean: clean
	rm -rf "$(VENV)"
