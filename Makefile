.PHONY: setup demo test bench

setup:
	@bash scripts/setup.sh

demo: setup
	.venv/bin/ssda-viz demo --out demo-out

# Two workers: the machines these run on have two cores, and most tests wait on a subprocess.
# loadgroup: the tests on Ray share one worker and so one local Ray (tests/conftest.py).
test: setup
	.venv/bin/python -m pytest -n 2 --dist loadgroup tests

bench: setup
	.venv/bin/python bench/run_all.py
