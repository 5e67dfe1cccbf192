# Two entry points for a fresh machine (see README):
#   make demo   set up the virtualenv and run the main job
#   make test   set up the virtualenv and run lint, type check and the test suite
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python

.PHONY: setup kernels vcan-setup demo test lint typecheck pytest clean

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[test,plot]'
	touch $@

setup: $(VENV)/.installed

# The numba kernels (dbc/runtime/jit.py: the estimator's and the plant physics') compile when
# first imported (~30 s of CPU in a fresh checkout) and are cached beside their modules: do
# it here, once, rather than inside the first session's start or the first test that starts
# one (about 1-1.5 s when current).
kernels: setup
	$(PY) -c "import ecu.estimation.estimator, plant.vehicle_kernel"

demo: setup kernels
	$(VENV)/bin/ddev-hil demo

lint: setup
	$(PY) -m ruff check .

typecheck: setup
	$(PY) -m mypy

# The real SocketCAN path is tested in a microVM (qemu + a Debian kernel with vcan), and the
# report page in headless Chromium: install what they need where we can (root with apt-get;
# a few minutes the first time, a no-op afterwards). Exit 3 from the script means "cannot
# install here": those tests then skip and say why.
vcan-setup: setup
	bash tools/microvm_setup.sh $(VENV) || [ $$? -eq 3 ]

pytest: setup kernels vcan-setup
	$(PY) -m pytest -q

test: lint typecheck pytest

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache .mypy_cache .ruff_cache
