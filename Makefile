# The two commands of README: `make demo` (main job on the built-in synthetic default), `make test`.
# Both set up the machine first (Debian packages, .venv); see scripts/setup.sh.
.PHONY: setup demo test bench
PY := .venv/bin/python
export PYOPENGL_PLATFORM ?= egl

setup:
	@bash scripts/setup.sh

demo: setup
	.venv/bin/armsight demo

test: setup
	.venv/bin/ruff check .
	$(PY) -m pytest -q tests

bench: setup
	$(PY) benchmarks/label_speed.py
	$(PY) benchmarks/simulate_speed.py
	$(PY) benchmarks/handeye.py --quick
	$(PY) benchmarks/inference_speed.py
