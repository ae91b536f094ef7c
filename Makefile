# The tentacle lab. `make demo` runs the simulated lab end to end; `make test` runs the tests.
# Every target first runs the idempotent set-up (a stamp makes it instant when nothing changed).
PY := .venv/bin/python

.PHONY: setup demo test bench clean

setup:
	@bash scripts/setup.sh

demo: setup
	$(PY) -m tentacle_lab.cli demo

test: setup
	$(PY) -m pytest $(PYTEST_ARGS)

bench: setup
	$(PY) -m bench.run_all

clean:
	rm -rf .venv build runs
