# Every target creates .venv by itself: a fresh clone needs only Python 3.11+ and make.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed-stamp

.PHONY: demo test test-fast fixtures bench browser docs-images clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e '.[dev]'
	touch $@

# The tests run on up to 4 cores (one per test file, whose fixtures its tests share): on 2 cores
# the suite takes 4.5 min instead of 7.7 min, as most of it runs on one core at a time.
TEST_WORKERS ?= $(shell $(PYTHON) -c "import os; n = len(os.sched_getaffinity(0)) if hasattr(os, 'sched_getaffinity') else os.cpu_count(); print(min(4, n or 1))")

test: $(STAMP) browser
	$(BIN)/python -m pytest -q -n $(TEST_WORKERS) --dist loadfile

# The morning report is checked in headless Chromium; Debian's package, installed when missing
# (CI runs as root on a fresh machine).
browser:
	@command -v chromium >/dev/null 2>&1 || command -v chromium-browser >/dev/null 2>&1 || \
	  { { [ "$$(id -u)" = 0 ] && apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null; } || \
	    echo "make: could not install chromium; the report-rendering test will be skipped"; }

test-fast: $(STAMP)
	$(BIN)/python -m pytest -q -n $(TEST_WORKERS) --dist loadfile -m 'not slow'

demo: $(STAMP)
	$(BIN)/python -m vctlog.demo out

# Screenshots of the demo's morning report for docs/report.md.
docs-images: $(STAMP) browser
	$(BIN)/python -m vctlog.demo out
	$(BIN)/python docs/screenshots.py out/report.html docs

# The bundled fixtures, regenerated exactly from their fixed seeds (tests check they still match).
fixtures: $(STAMP)
	$(BIN)/python -m vctlog.fixtures fixtures

# benchmarks/bench_report.py compares plotting libraries the package itself does not need.
bench: $(STAMP)
	$(BIN)/python -m pip install -q -e '.[dev,bench]'
	for b in benchmarks/bench_*.py; do $(BIN)/python $$b || exit 1; done

clean:
	rm -rf $(VENV) out .pytest_cache
