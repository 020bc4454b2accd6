# make demo: the full multi-process reaching demo (records an MCAP file, prints its result)
# make test: the lint (ruff check, ruff format --check), then the whole test suite, slow
# multi-process tests included
VENV ?= .venv
export MUJOCO_GL ?= egl

.PHONY: demo test test-fast bench lint setup

setup:
	@VENV=$(VENV) bash deploy/scripts/bootstrap.sh

demo: setup
	$(VENV)/bin/aicub demo

# Two test files at a time: most multi-process tests run in lockstep, one core's worth of
# processes that wait on each other, so two keep both cores busy (whole files, so that a
# module's stack is started once per worker).
test: lint
	$(VENV)/bin/python -m pytest -q -n 2 --dist loadfile

test-fast: setup
	$(VENV)/bin/python -m pytest -q -m "not slow"

bench: setup
	@for b in benchmarks/*_bench.py; do m=$$(basename $$b .py); echo "== $$m"; \
		$(VENV)/bin/python -m benchmarks.$$m || exit 1; done

lint: setup
	$(VENV)/bin/ruff check . && $(VENV)/bin/ruff format --check .
