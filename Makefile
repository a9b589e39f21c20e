# smva: `make demo` and `make test` set everything up on a fresh machine (Debian + pyenv's Python 3.12).
SHELL := /bin/bash
VENV := .venv
PY := $(VENV)/bin/python
# Debian packages: EGL/OSMesa for headless MuJoCo, FFmpeg for torchcodec's video decoding,
# PostgreSQL for the store's server tests, TeX to check that the LaTeX tables compile, Chromium to
# render the HTML report in its test.
DEB_PACKAGES := libegl1 libegl-mesa0 libgl1-mesa-dri libosmesa6 ffmpeg postgresql g++ ninja-build \
	texlive-latex-base texlive-latex-recommended chromium
PYTHON312 := $(shell for p in python3.12 $$HOME/.pyenv/versions/3.12*/bin/python3.12; do \
	$$p -c 'import sys; assert sys.version_info[:2] == (3, 12)' 2>/dev/null && echo $$p && break; done)
export HF_HUB_OFFLINE ?= 1
export MUJOCO_GL ?= egl
export PYOPENGL_PLATFORM ?= egl

.PHONY: setup demo test test-fast bench gpu-wheels lint system-packages example-db clean mutate

setup: system-packages $(VENV)/.installed

system-packages:
	@missing=$$(for p in $(DEB_PACKAGES); do dpkg -s $$p >/dev/null 2>&1 || echo $$p; done); \
	if [ -n "$$missing" ]; then \
		echo "installing Debian packages: $$missing"; \
		SUDO=$$([ "$$(id -u)" = 0 ] || echo sudo); \
		$$SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -qq --no-install-recommends $$missing; \
	fi

$(VENV)/bin/python:
	@test -n "$(PYTHON312)" || { echo "error: Python 3.12 not found (install it, e.g. pyenv install 3.12)"; exit 1; }
	$(PYTHON312) -m venv $(VENV)

# Reinstall only when the project's requirements change; constraints.txt pins every resolved version.
# plugins/lerobot_policy_smolmamba lets lerobot's own scripts (lerobot-eval, lerobot-train, ...) load our checkpoints.
$(VENV)/.installed: $(VENV)/bin/python pyproject.toml setup.py constraints.txt plugins/lerobot_policy_smolmamba/pyproject.toml
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -c constraints.txt -e '.[test]' -e plugins/lerobot_policy_smolmamba
	touch $@

demo: setup
	$(VENV)/bin/smva quickstart

# Both cores: whole test files go to pytest-xdist workers (--dist loadfile), since a file's tests share its
# module fixtures and some build on the one before (test_doctor's verdict cache). TEST_WORKERS=0: one process.
TEST_WORKERS ?= 2
test: setup
	$(VENV)/bin/pytest -q -n $(TEST_WORKERS) --dist loadfile

# The inner loop: every test that needs neither the simulator nor more than a few seconds (README: Tests).
test-fast: setup
	$(VENV)/bin/pytest -q -n $(TEST_WORKERS) --dist loadfile -m "not sim and not slow"

bench: setup
	@for b in benchmarks/bench_*.py; do echo "== $$b"; $(PY) $$b || exit 1; done

# For a GPU box that has torch and transformers but not lerobot: lerobot and the small pure-Python packages
# it imports, plus pytest for the CUDA tests, as wheels in build/gpu-wheels (see README, Benchmarks).
GPU_WHEELS := lerobot draccus mergedeep typing-inspect mypy_extensions num2words docopt einops jsonlines \
	termcolor toml pytest pluggy iniconfig pytest-timeout
gpu-wheels: setup
	$(PY) -m pip download -q --no-deps -c constraints.txt -d build/gpu-wheels $(GPU_WHEELS)
	@du -sh build/gpu-wheels

# ruff's rules and style, and the layers contract that lint-imports checks, are configured in pyproject.toml.
lint: setup
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .
	$(VENV)/bin/lint-imports --no-cache --no-logo

# Mutation testing of the modules that decide numbers, before a stop (not in CI, not in `make test`: it takes
# half an hour or more). [tool.mutmut] in pyproject.toml names the modules and the fast tests that guard them;
# verdicts are cached in mutants/, so a second run tests only what changed. README: Mutation testing.
mutate: setup
	@test -x $(VENV)/bin/mutmut || $(PY) -m pip install -q -c constraints.txt -e '.[mutate]'
	$(VENV)/bin/mutmut run --max-children $(TEST_WORKERS)
	$(VENV)/bin/mutmut results

example-db: setup
	$(PY) scripts/build_example_db.py results.db.example

clean:
	rm -rf $(VENV) .pytest_cache
