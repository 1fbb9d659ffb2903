.PHONY: setup demo test bench lock

setup:
	@bash scripts/setup.sh

demo: setup
	.venv/bin/ssda-viz demo --out demo-out

# Two workers: the machines these run on have two cores, and most tests wait on a subprocess.
# loadgroup: the tests on Ray share one worker and so one local Ray (tests/conftest.py).
test: setup
	.venv/bin/python -m pytest -n 2 --dist loadgroup tests

# Re-resolve what set-up asks for (pyproject.toml, scripts/requirements-nuscenes.txt) and write
# requirements.lock and scripts/requirements-nuscenes.lock with every version and hash.
lock: setup
	.venv/bin/python scripts/lock.py

bench: setup
	.venv/bin/python bench/run_all.py
