#!/usr/bin/env bash
# Run `markov-fdi bench` against a separate diagnoser process on tcp/127.0.0.1, so that
# the diagnoser's CPU per sample is its own (the bench reads it from the status).
#
#   scripts/bench_external.sh [--config FILE] [--workers N] -- BENCH-ARGS...
#   e.g. scripts/bench_external.sh --config scripts/bench_tiny.toml -- --plants 100 --rate-hz 500 --duration-s 10
#
# Trains a model for the config once (kept in target/bench-models/), starts
# `markov-fdi diagnose` listening on a free loopback port, runs the bench as a zenoh
# client of it, then stops the diagnoser (SIGTERM) and prints its final totals and its
# whole-run CPU from /proc. DIAGNOSER_BIN=path runs another build of the diagnoser
# (e.g. an older one, for a before/after comparison with the same generator).
set -euo pipefail
cd "$(dirname "$0")/.."
config=config/paper.toml
workers=()
while [[ $# -gt 0 ]]; do
  case "$1" in
    --config) config=$2; shift 2 ;;
    --workers) workers=(--workers "$2"); shift 2 ;;
    --) shift; break ;;
    *) echo "unknown option $1 (bench arguments go after --)" >&2; exit 2 ;;
  esac
done
source scripts/lib.sh
ensure_release_bin
model=$(model_for "$config")
port=$(free_port)
log=$(mktemp)
${DIAGNOSER_BIN:-$bin} diagnose --config "$config" --model "$model" --listen "tcp/127.0.0.1:$port" "${workers[@]}" 2> "$log" &
diag=$!
trap 'kill -TERM $diag 2>/dev/null || true; wait $diag 2>/dev/null || true; rm -f "$log"' EXIT
# Wait (at most 20 s) until the diagnoser listens.
for _ in $(seq 400); do
  (exec 3<>"/dev/tcp/127.0.0.1/$port") 2>/dev/null && break
  kill -0 $diag 2>/dev/null || { cat "$log" >&2; exit 1; }
  sleep 0.05
done
$bin bench --config "$config" --model "$model" --mode client --connect "tcp/127.0.0.1:$port" "$@"
cpu=$(awk -v hz="$(getconf CLK_TCK)" '{ sub(/^.*\) /, ""); print ($12 + $13) / hz }' /proc/$diag/stat)
kill -TERM $diag
wait $diag || true
tail -n 1 "$log" | CPU=$cpu python3 -c '
import json, os, sys
s = json.loads(sys.stdin.read())
plants = s.get("plants", {}).values()
processed = sum(p.get("processed", 0) for p in plants)
rejected = sum(sum(p.get("rejected", {}).values()) for p in plants)
cpu = float(os.environ["CPU"])
print(f"diagnoser whole run: {processed} samples processed, {rejected} rejected, process CPU {cpu:.2f} s"
      + (f" = {cpu * 1e6 / processed:.1f} us/sample (startup and idle included)" if processed else ""))
' || true
