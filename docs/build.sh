#!/usr/bin/env bash
# Build the documentation into docs/_build/html, warnings as errors.
#
#   docs/build.sh              executed demos (cached in docs/_build/.demo-cache)
#   docs/build.sh --fast       demos rendered without executing them (tests/test_docs.py)
#   docs/build.sh --force      execute every demo again
#   docs/build.sh --out DIR    build into DIR (html/ and doctrees/ under it)
set -euo pipefail
DOCS="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
ROOT="$(dirname "$DOCS")"
PY="${DOCS_PYTHON:-$ROOT/.venv/bin/python}"   # not PYTHON: that picks the venv's interpreter in make
OUT="$DOCS/_build"
MODE=cache
while [ $# -gt 0 ]; do
  case "$1" in
    --fast) MODE=off ;;
    --force) MODE=force ;;
    --out) OUT="$2"; shift ;;
    -h|--help) sed -n 2,8p "$0"; exit 0 ;;
    *) echo "docs/build.sh: unknown option $1 (allowed: --fast, --force, --out DIR)" >&2; exit 2 ;;
  esac
  shift
done
export XDG_CACHE_HOME="${XDG_CACHE_HOME:-$ROOT/.cache}"   # the FFCx JIT cache of the checkout
export NONLOCAL_DOCS_DEMOS="$MODE"
cd "$ROOT"
exec "$PY" -m sphinx -W --keep-going -q -b html -d "$OUT/doctrees" "$DOCS" "$OUT/html"
