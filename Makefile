SHELL := /bin/bash
LINT_PATHS := sb3_blocks tests benchmarks examples

# The README's test command (what .ci/run executes).
pytest:
	python -m pytest -m "not expensive" --durations=15

# Every test, the slow ones included.
pytest-all:
	python -m pytest --durations=15

type:
	mypy sb3_blocks

lint:
	ruff check $(LINT_PATHS)

format:
	ruff format $(LINT_PATHS)
	ruff check --fix $(LINT_PATHS)

check-codestyle:
	ruff format --check $(LINT_PATHS)

.PHONY: pytest pytest-all type lint format check-codestyle
