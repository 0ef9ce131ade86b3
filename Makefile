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
	$(BIN)/python -m pytest -n 2 -q -p no:cacheprovider --doctest-modules tests src/coadapt

test-slow: $(STAMP)
# the end-to-end checks (SBC, the README's command lines, the CLI's fits) and the notebooks, executed
	$(BIN)/python -m pytest -n 2 -q -m slow tests -p no:cacheprovider
	$(BIN)/python -m pytest -n 2 -q --nbmake --nbmake-timeout=600 -p no:cacheprovider notebooks

bench: $(STAMP)
	for f in benchmarks/bench_*.py; do $(BIN)/python $$f || exit 1; done

clean:
	rm -rf $(VENV) coadapt-demo
