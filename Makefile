# Two commands on a fresh Debian 12 machine with Python 3.11: `make demo` and `make test`.
# Both are idempotent: the venv and the system packages are set up once, then reused.

PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.phenorig-installed
# libusb: pyrealsense2 and open3d link it; libgomp1: open3d's OpenMP runtime.
APT_PKGS := libusb-1.0-0 libgomp1
# chromium renders the campaign report in the report test.
APT_TEST_PKGS := chromium

.PHONY: demo test fixtures bench system-deps test-system-deps clean

demo: $(STAMP)
	$(VENV)/bin/phenorig demo

test: $(STAMP) test-system-deps
	$(PY) -m pytest -q

fixtures: $(STAMP)
	$(PY) -m phenorig.sim.fixtures fixtures

bench: $(STAMP)
	for b in bench/*.py; do $(PY) $$b || exit 1; done

system-deps:
	@./.ci/apt-ensure $(APT_PKGS)
	@$(PYTHON) -c 'import ensurepip, venv' 2>/dev/null || ./.ci/apt-ensure python3-venv

test-system-deps:
	@./.ci/apt-ensure $(APT_TEST_PKGS) || echo "warning: could not install $(APT_TEST_PKGS); the report browser test will skip"

$(STAMP): pyproject.toml setup.py | system-deps
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[test]'
	@touch $@

clean:
	rm -rf $(VENV) build *.egg-info
