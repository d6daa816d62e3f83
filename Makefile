.PHONY: setup run test bench

setup:
	bash scripts/setup.sh

# The main job: the web app (API + viewer) with the demo structures.
run: setup
	.venv/bin/inspection-planner serve

# The whole test suite, after the linter and the type check of the library.
test: setup
	.venv/bin/ruff check .
	.venv/bin/ruff format --check .
	.venv/bin/mypy
	.venv/bin/python -m pytest -q

bench: setup
	for b in bench/*.py; do .venv/bin/python -m bench.$$(basename $$b .py) || exit 1; done
