# acevis: the two commands are `make demo` and `make test` (both set up first, idempotently).
PY := .venv/bin/python
ACEVIS := .venv/bin/acevis
OUT ?= out/demo
POLICY ?= ace-nbv
SEED ?= 3
# SCENE=hard:shelf (or hard:overhang, hard:cubby, hard:tall-neighbours, hard:corner): one hard Table-2 scene
SCENE ?=
DEMO_ARGS = $(if $(SCENE),--preset table2 --sim-scenes $(SCENE) --seed $(if $(filter command line,$(origin SEED)),$(SEED),1000000),--preset table1 --seed $(SEED))

.PHONY: setup setup-browser demo test test-fast bench reproduce lint check-libs clean

setup:
	bash scripts/setup.sh

setup-browser:
	bash scripts/setup.sh --browser

demo: setup
	$(ACEVIS) run --policy $(POLICY) $(DEMO_ARGS) --out $(OUT)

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
