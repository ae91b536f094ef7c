# The tentacle lab. `make demo` runs the simulated lab end to end; `make test` runs the tests.
# Every target first runs the idempotent set-up (a stamp makes it instant when nothing changed).
PY := .venv/bin/python

.PHONY: setup demo test test-all lint bench clean

# EXTRAS=pylon also installs pypylon (Basler cameras for camera_node); any target passes it on
setup:
	@EXTRAS="$(EXTRAS)" bash scripts/setup.sh

demo: setup
	$(PY) -m tentacle_lab.cli demo

# the everyday suite: slow tests (fine FEM meshes, solver training, long soaks) are left to test-all
test: setup
	$(PY) -m pytest -m "not slow" $(PYTEST_ARGS)

test-all: setup
	$(PY) -m pytest $(PYTEST_ARGS)

lint: setup
	$(PY) -m ruff check .
	$(PY) -m ruff format --check .
	$(PY) -m mypy

# every benchmark at its default size (<= 30 min); BENCH_ARGS=--quick is the smoke run, --full the long one
bench: setup
	$(PY) -m bench.run_all $(BENCH_ARGS)

clean:
	rm -rf .venv build runs
