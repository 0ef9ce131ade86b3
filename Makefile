# Two commands do everything on a fresh machine: `make demo` and `make test`.
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: demo test test-slow bench install clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test,notebook]'
# the Overcooked human trials (docs/human_data.md); --no-deps: its gym and pygame are never needed
	$(BIN)/python -m pip install --quiet --no-deps overcooked-ai==1.1.0
	touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(BIN)/coadapt demo --out coadapt-demo

test: $(STAMP)
	$(BIN)/python -m pytest -n 2 -q --nbmake --nbmake-timeout=600 -p no:cacheprovider --doctest-modules tests notebooks src/coadapt

test-slow: $(STAMP)
	$(BIN)/python -m pytest -q -m slow tests -p no:cacheprovider

bench: $(STAMP)
	for f in benchmarks/bench_*.py; do $(BIN)/python $$f || exit 1; done

clean:
	rm -rf $(VENV) coadapt-demo
