#!/usr/bin/env bash
# Everything `make test` checks, in order: format, lint, types, Python tests, web tests, browser
# tests. Any failure fails the run. `check.sh lint` stops after the static checks.
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=.venv/bin

echo "== format and lint (ruff)"
$BIN/ruff format --check --config server/pyproject.toml server/src tests
$BIN/ruff check --config server/pyproject.toml server/src tests
echo "== types (mypy --strict)"
$BIN/mypy --config-file server/pyproject.toml server/src/phonepose
echo "== types (tsc --strict)"
(cd web && npx tsc --noEmit -p .)
[ "${1:-}" = "lint" ] && exit 0

echo "== web unit tests (vitest)"
(cd web && npx vitest run)
echo "== Python and browser tests (pytest)"
$BIN/pytest
