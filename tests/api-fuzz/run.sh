#!/usr/bin/env bash
# Fuzzes the REST API with schemathesis against a real server on loopback: every check
# (`--checks all`: server errors, responses and status codes against the document, schema-valid
# requests accepted, schema-violating requests rejected, SSE events) on every operation of the
# document the server itself serves. Any failure fails the run.
#
# usage: tests/api-fuzz/run.sh BINARY [BUNDLE] [MAX_EXAMPLES] [SEED]
set -euo pipefail
binary=$(realpath "$1")
bundle=$(realpath "${2:-models/motionglot-tiny}")
examples=${3:-40}
seed=${4:-1}
tools=${CI_TOOLS:-/tmp/motionglot-ci-tools}
venv="$tools/schemathesis-venv"
if [ ! -x "$venv/bin/schemathesis" ]; then
    python3 -m venv "$venv"
    "$venv/bin/pip" install --quiet --disable-pip-version-check schemathesis==4.32.5
fi

work=$(mktemp -d)
trap 'kill "$server" 2>/dev/null || true; wait "$server" 2>/dev/null || true; rm -rf "$work"' EXIT
"$binary" serve --bundle "$bundle" --http-addr 127.0.0.1:0 --grpc-addr off >"$work/addresses" 2>"$work/server.log" &
server=$!
for _ in $(seq 1 100); do
    grep -q '"http"' "$work/addresses" 2>/dev/null && break
    sleep 0.1
done
addr=$(sed -n 's/.*"http":"\([^"]*\)".*/\1/p' "$work/addresses")
[ -n "$addr" ] || { cat "$work/server.log"; echo "the server did not start" >&2; exit 1; }

# schemathesis keeps its example database in the working directory: keep it out of the checkout.
cd "$work"
"$venv/bin/schemathesis" run "http://$addr/openapi.json" --checks all \
    --max-examples "$examples" --seed "$seed" --no-color
kill -0 "$server" || { cat "$work/server.log"; echo "the server died" >&2; exit 1; }
