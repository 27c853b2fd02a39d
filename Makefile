# dmpano developer tasks. The two to know: `make demo` and `make test`.
#
#   make setup      editable install with the dev tools (pytest, ruff, pre-commit ...)
#   make demo       render the bundled synthetic sweep, build its DMP bundle, score both
#   make test       every test, slow ones included
#   make test-fast  the tests not marked slow
#   make lint       ruff check + ruff format --check (what CI runs)
#   make format     apply ruff's fixes and formatting
#   make bench      benchmarks
#   make docs       refresh the generated option tables in docs/cli.md

PYTHON ?= python
DMPANO := $(PYTHON) -m dmpano
DEMO := demo_out
# written by `make setup`; demo and bench reinstall only when pyproject.toml changes
SETUP_STAMP := build/.setup-stamp

.PHONY: setup demo test test-fast lint format bench docs clean

# later: the viewer build goes here too
setup:
	$(PYTHON) -m pip install -e '.[dev]'
	@mkdir -p $(dir $(SETUP_STAMP)) && touch $(SETUP_STAMP)

$(SETUP_STAMP): pyproject.toml
	$(MAKE) setup

demo: $(SETUP_STAMP)
	$(DMPANO) synth bundled -o $(DEMO)/sweep --force --quiet
	$(DMPANO) build $(DEMO)/sweep/sweep.mp4 -o $(DEMO)/bundle --force
	$(PYTHON) bench/accuracy.py $(DEMO)/sweep $(DEMO)/bundle

# pytest exits 5 when it collects no test; make fails on any non-zero exit, so an
# empty or mis-configured suite fails too.
test:
	$(PYTHON) -m pytest -q

test-fast:
	$(PYTHON) -m pytest -q -m "not slow"

lint:
	$(PYTHON) -m ruff check .
	$(PYTHON) -m ruff format --check .

format:
	$(PYTHON) -m ruff check --fix .
	$(PYTHON) -m ruff format .

# benchmarks: figures for the README and the issue notes (not tests; several minutes)
bench: demo
	$(PYTHON) bench/motion.py

clean:
	rm -rf $(DEMO) build .pytest_cache .ruff_cache

# refresh the generated option tables in docs/cli.md (tests/test_cli.py checks them)
docs:
	$(PYTHON) -c "from dmpano.cli import refresh_docs; refresh_docs('docs/cli.md')"
