# dmpano developer tasks. The two to know: `make demo` and `make test`.
#
#   make setup      editable install with the dev tools (pytest, ruff, pre-commit ...)
#                   and the browser viewer (make viewer)
#   make viewer     build the browser viewer into viewer/dist/ (npm ci + esbuild)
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

.PHONY: setup viewer demo test test-fast lint format bench docs clean

setup:
	$(PYTHON) -m pip install -e '.[dev]'
	$(MAKE) viewer
	@mkdir -p $(dir $(SETUP_STAMP)) && touch $(SETUP_STAMP)

$(SETUP_STAMP): pyproject.toml viewer/package-lock.json
	$(MAKE) setup

# the browser viewer (`dmpano view` / `dmpano export` serve viewer/dist/); without npm the
# viewer is not built and its browser tests skip with that reason
viewer:
	@if command -v npm >/dev/null 2>&1; then \
		cd viewer && npm ci --no-audit --no-fund && npm run build; \
	else \
		echo "npm not found: the viewer (viewer/dist/) is not built"; \
	fi

demo: $(SETUP_STAMP)
	$(DMPANO) synth bundled -o $(DEMO)/sweep --force --quiet
	$(DMPANO) build $(DEMO)/sweep/sweep.mp4 -o $(DEMO)/bundle --force
	$(PYTHON) bench/accuracy.py $(DEMO)/sweep $(DEMO)/bundle

# pytest exits 5 when it collects no test; make fails on any non-zero exit, so an
# empty or mis-configured suite fails too.
# one pytest process per core (pytest-xdist); a file's tests stay in one process, so that
# its module fixtures (built sweeps, real clips, the browser) are made once
XDIST := -n auto --dist loadfile

test:
	$(PYTHON) -m pytest -q $(XDIST)

test-fast:
	$(PYTHON) -m pytest -q $(XDIST) -m "not slow"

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
	rm -rf $(DEMO) build .pytest_cache .ruff_cache viewer/dist

# refresh the generated option tables in docs/cli.md (tests/test_cli.py checks them)
docs:
	$(PYTHON) -c "from dmpano.cli import refresh_docs; refresh_docs('docs/cli.md')"
