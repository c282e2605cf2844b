# The two commands of the README, and the pieces they are made of.
.PHONY: setup demo test lint bench

setup:
	./scripts/setup.sh

demo: setup
	.venv/bin/unic demo --out demo-out

lint: setup
	.venv/bin/ruff check .

test: setup lint  # one pytest-xdist worker per core, one torch thread each (tests/conftest.py)
	.venv/bin/python -m pytest -q -n auto

bench: setup
	.venv/bin/python -m bench.record_speed --presets tiny demo bench paper
