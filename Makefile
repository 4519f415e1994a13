# Two commands for users: `make demo` and `make test`. Both set everything up on a fresh clone.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.dapuzzo-installed
export MPLBACKEND ?= Agg
export VTK_DEFAULT_OPENGL_WINDOW ?= vtkEGLRenderWindow
export PYVISTA_OFF_SCREEN ?= true

.PHONY: demo test lint bench setup clean clean-cache browser-setup

setup: $(STAMP)

$(STAMP): environment/requirements-lock.txt pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --disable-pip-version-check -r environment/requirements-lock.txt
	$(PY) -m pip install -q --disable-pip-version-check --no-deps -e .
	@touch $(STAMP)

demo: $(STAMP)
	$(PY) -m dapuzzo_nb.batch.demo demo_output

test: $(STAMP)
	$(PY) -m ruff check dapuzzo_nb tests bench
	$(PY) -m pytest -n 2 --dist loadfile tests notebooks --nbmake

# the kernels beside OpenCV, and the whole `dapuzzo` processes beside the in-process calls (bench/README.md)
bench: $(STAMP)
	$(PY) bench/lsm.py --json bench/out/lsm.json
	$(PY) bench/lsm_textures.py --json bench/out/lsm_textures.json
	$(PY) bench/process.py --json bench/out/process.json

clean: clean-cache
	rm -rf demo_output bench/out .pytest_cache

# numba's on-disk cache, all of it (dapuzzo_nb.kernel_cache drops the stale part by itself on import)
clean-cache:
	find dapuzzo_nb -name '*.nbi' -delete -o -name '*.nbc' -delete

# Debian's chromium for the real-browser test (tests/test_browser_*.py; Playwright drives it, no browser download)
browser-setup:
	@command -v chromium >/dev/null 2>&1 || { SUDO=$$( [ "$$(id -u)" = 0 ] || echo sudo ); \
		$$SUDO apt-get update -q && $$SUDO apt-get install -y -q chromium; }
	@chromium --version
