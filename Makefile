# The two commands of README: `make demo` (main job on the built-in synthetic default), `make test`.
# Both set up the machine first (Debian packages, .venv); see scripts/setup.sh.
.PHONY: setup demo test bench
PY := .venv/bin/python
export PYOPENGL_PLATFORM ?= egl
# test processes (pytest-xdist; each gets one torch thread, tests/conftest.py); a test file stays on one
# process, so its module fixtures are made once. TEST_WORKERS=0 runs the suite in this process.
TEST_WORKERS ?= 2

setup:
	@bash scripts/setup.sh

demo: setup
	.venv/bin/armsight demo

test: setup
	.venv/bin/ruff check .
	$(PY) -m pytest -q -n $(TEST_WORKERS) --dist loadfile tests

bench: setup
	$(PY) benchmarks/label_speed.py
	$(PY) benchmarks/simulate_speed.py
	$(PY) benchmarks/handeye.py --quick
	$(PY) benchmarks/inference_speed.py
	.venv/bin/armsight results-doc --goals
