# Common verbs; each sets up .venv first (scripts/setup.sh).
.PHONY: setup test test-slow quick bench lint docs
setup:
	bash scripts/setup.sh
test:
	bash scripts/test.sh
test-slow:
	bash scripts/setup.sh && .venv/bin/python -m pytest -q -m slow
quick:
	bash scripts/run.sh
bench: setup
	.venv/bin/sosrl bench filter
lint: setup
	.venv/bin/ruff format --check src tests benchmarks examples && .venv/bin/ruff check src tests benchmarks examples && .venv/bin/mypy
docs:
	bash scripts/docs.sh
