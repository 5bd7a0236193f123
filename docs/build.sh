#!/usr/bin/env bash
# The API reference, from the docstrings: build/api/index.html (build/ is not committed).
# Fails on any warning pdoc prints, so that a docstring it cannot render fails CI.
set -euo pipefail
cd "$(dirname "$0")/.."

log="$(mktemp)"
trap 'rm -f "$log"' EXIT
rm -rf build/api
.venv/bin/python -m pdoc models inference experiments -o build/api 2> "$log" || {
    cat "$log" >&2
    echo "docs/build.sh: pdoc failed" >&2
    exit 1
}
if grep -q "Warn" "$log"; then
    cat "$log" >&2
    echo "docs/build.sh: pdoc printed $(grep -c "Warn" "$log") warning(s); fix the docstrings above" >&2
    exit 1
fi
cat "$log" >&2
echo "API reference: build/api/index.html"
