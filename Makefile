.PHONY: setup demo test bench

setup:
	@bash scripts/setup.sh

demo: setup
	.venv/bin/ssda-viz demo --out demo-out

# Two workers: the machines these run on have two cores, and most tests wait on a subprocess.
test: setup
	.venv/bin/python -m pytest -n 2 tests

bench: setup
	.venv/bin/python bench/run_all.py
