.PHONY: setup demo test bench

setup:
	@bash scripts/setup.sh

demo: setup
	.venv/bin/ssda-viz demo --out demo-out

test: setup
	.venv/bin/python -m pytest tests

bench: setup
	.venv/bin/python bench/run_all.py
