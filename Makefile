# phonepose: `make run` serves the app, `make test` checks everything. Both do all set-up.
SHELL := /bin/bash
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
WEB_SOURCES := $(shell find web/src web/index.html web/phone web/public web/vite.config.ts web/tsconfig.json -type f 2>/dev/null)
CHROMIUM := /usr/bin/chromium

.PHONY: run test lint unit browser bench fuzz setup web clean

run: $(VENV)/.installed web/dist/.built
	$(BIN)/phonepose serve

test: $(VENV)/.installed web/dist/.built $(CHROMIUM)
	bash scripts/check.sh

lint: $(VENV)/.installed web/node_modules/.installed
	bash scripts/check.sh lint

bench: $(VENV)/.installed
	$(BIN)/phonepose bench accuracy
	$(BIN)/phonepose bench speed

# Property-based fuzzing with a large budget (`make test` runs the same tests at a small one).
fuzz: $(VENV)/.installed
	PHONEPOSE_FUZZ=long $(BIN)/pytest -q tests/server/test_fuzz_protocol.py \
		tests/server/test_fuzz_csv.py tests/server/test_fuzz_import.py tests/server/test_fuzz_api.py \
		tests/server/test_fuzz_live.py

setup: $(VENV)/.installed web/dist/.built

web: web/dist/.built

# Python: a virtual environment at the repository root with the package (editable) and the
# test tools. Re-made only when pyproject.toml changes.
$(VENV)/.installed: server/pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e 'server[dev]'
	touch $@

# Web: npm ci (from the lock) and the vite build into web/dist.
web/node_modules/.installed: web/package.json web/package-lock.json
	cd web && npm ci --no-audit --no-fund
	touch $@

web/dist/.built: web/node_modules/.installed $(WEB_SOURCES)
	cd web && npm run build
	touch $@

# Browser tests use Debian's Chromium (Playwright cannot download its own browser here).
$(CHROMIUM):
	apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium

clean:
	rm -rf $(VENV) web/node_modules web/dist
