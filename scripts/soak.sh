#!/usr/bin/env bash
# Soak test: starts `motionglot serve` on the shipped model (release build), drives mixed REST,
# REST + SSE and gRPC-stream load for DURATION seconds with `motionglot bench soak`, and prints
# one JSON line per minute (requests, errors, p50/p90/p99 latency, the server's RSS) and a
# summary with the RSS growth after the first minute.
#
#   scripts/soak.sh [DURATION_S] [CONCURRENCY]       (defaults 1800 s, 8 clients)
set -euo pipefail
cd "$(dirname "$0")/.."
duration=${1:-1800}
concurrency=${2:-8}
bin=${MOTIONGLOT_BIN:-target/release/motionglot}
[ -x "$bin" ] || cargo build --release -p motionglot
ports=$(mktemp)
"$bin" serve --http-addr 127.0.0.1:0 --grpc-addr 127.0.0.1:0 > "$ports" 2>/dev/null &
server=$!
trap 'kill $server 2>/dev/null || true; rm -f "$ports"' EXIT
for _ in $(seq 100); do [ -s "$ports" ] && break; sleep 0.1; done
http=$(python3 -c 'import json,sys; print(json.loads(open(sys.argv[1]).readline())["http"])' "$ports")
grpc=$(python3 -c 'import json,sys; print(json.loads(open(sys.argv[1]).readline())["grpc"])' "$ports")
"$bin" bench soak --url "http://$http" --grpc-url "http://$grpc" --pid "$server" \
    --duration-s "$duration" --concurrency "$concurrency"
