# acevis: the two commands are `make demo` and `make test` (both set up first, idempotently).
PY := .venv/bin/python
ACEVIS := .venv/bin/acevis
OUT ?= out/demo
POLICY ?= ace-nbv
SEED ?= 3

.PHONY: setup setup-browser demo test test-fast bench reproduce lint check-libs clean

setup:
	bash scripts/setup.sh

setup-browser:
	bash scripts/setup.sh --browser

demo: setup
	$(ACEVIS) run --policy $(POLICY) --preset table1 --seed $(SEED) --out $(OUT)

test: setup-browser
	$(PY) -m pytest -q

test-fast: setup
	$(PY) -m pytest -q -m "not slow and not browser and not sim"

bench: setup
	$(ACEVIS) bench

reproduce: setup
	bash scripts/reproduce_table1.sh

check-libs: setup
	$(PY) scripts/check_system_libs.py .venv

lint:
	.venv/bin/ruff check acevis tests scripts recordings
	.venv/bin/mypy acevis

clean:
	rm -rf out .pytest_cache
