# ipss_ros: set-up, tests, demo and benchmarks. Every target that runs code first brings
# .venv up to date from requirements.txt (exact pins) and installs this package into it
# in editable mode, so a fresh machine needs nothing but python3.
#
#   make demo    the main job
#   make test    the test suite (what .ci/run calls)
#   make bench   every bench/*.py in turn
#   make venv    only the set-up
#   make clean   build/test outputs (keeps .venv); make distclean also removes .venv

PYTHON ?= python3
VENV := .venv
VPY := $(VENV)/bin/python
PIP := $(VPY) -m pip --disable-pip-version-check -q
REQ_STAMP := $(VENV)/.stamp-requirements
PKG_STAMP := $(VENV)/.stamp-package
PYTEST_ARGS ?=
DEMO_ARGS ?=

# Keep all DDS traffic on this machine, and give each make run its own domain (0-101;
# higher ids collide with the ephemeral port range) so parallel runs do not cross-talk.
export ROS_AUTOMATIC_DISCOVERY_RANGE ?= LOCALHOST
ifeq ($(origin ROS_DOMAIN_ID),undefined)
ROS_DOMAIN_ID := $(shell echo $$(( $$$$ % 90 + 10 )))
endif
export ROS_DOMAIN_ID


.PHONY: venv venv-stamps test demo bench clean distclean

# A venv whose interpreter does not start, lacks pip, or was made by another Python
# minor version than $(PYTHON) is removed and made again from scratch.
venv:
	@if [ -e $(VENV) ]; then \
	  want=$$($(PYTHON) -c 'import sys; print("%d.%d" % sys.version_info[:2])'); \
	  have=$$($(VPY) -c 'import sys, pip; print("%d.%d" % sys.version_info[:2])' 2>/dev/null || true); \
	  if [ "$$want" != "$$have" ]; then \
	    echo "$(VENV) is broken or not Python $$want (found '$$have'): recreating it"; \
	    rm -rf $(VENV); \
	  fi; \
	fi
	@$(MAKE) --no-print-directory venv-stamps

# (internal) evaluated only after the health check above has had its say.
venv-stamps: $(PKG_STAMP)
	@:

$(REQ_STAMP): requirements.txt Makefile
	@if [ ! -x $(VPY) ]; then echo "creating $(VENV) with $(PYTHON)"; $(PYTHON) -m venv $(VENV); fi
	@echo "installing requirements.txt into $(VENV)"
	$(PIP) install -r requirements.txt
	@touch $@

# PEP 660 editable install: the console scripts land in $(VENV)/bin (setup.cfg's
# script_dir/install_scripts only steer colcon's setup.py install into lib/ipss_ros).
$(PKG_STAMP): $(REQ_STAMP) setup.py setup.cfg package.xml
	$(PIP) install --no-deps -e .
	@$(VPY) -c 'import importlib.metadata as md, pathlib, sys; eps = [e.name for e in md.distribution("ipss_ros").entry_points if e.group == "console_scripts"]; missing = [n for n in eps if not pathlib.Path(sys.prefix, "bin", n).is_file()]; sys.exit(("console scripts missing from $(VENV)/bin: %s" % missing) if missing or not eps else 0)'
	@touch $@

test: venv
	$(VPY) -m pytest $(PYTEST_ARGS)

demo: venv
	$(VPY) -m ipss_ros.tools.demo $(DEMO_ARGS)

bench: venv
	@set -e; found=0; for f in bench/*.py; do \
	  [ -f "$$f" ] || continue; case "$${f##*/}" in _*) continue;; esac; found=1; \
	  echo "== $$f"; $(VPY) "$$f"; \
	done; \
	if [ $$found = 0 ]; then echo "no bench/*.py to run"; fi

clean:
	rm -rf build install log bench/out out *.egg-info .pytest_cache
	find . -path ./$(VENV) -prune -o -name __pycache__ -type d -prune -exec rm -rf {} +

distclean: clean
	rm -rf $(VENV)
