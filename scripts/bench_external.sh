#!/usr/bin/env bash
# Run `markov-fdi bench` against a separate diagnoser process on tcp/127.0.0.1, so that
# the diagnoser's CPU per sample is its own (the bench reads it from the status).
#
#   scripts/bench_external.sh [--config FILE] [--workers N] [--router] -- BENCH-ARGS...
#   e.g. scripts/bench_external.sh --config scripts/bench_tiny.toml -- --plants 100 --rate-hz 500 --duration-s 10
#
# Trains a model for the config once (kept in target/bench-models/), starts
# `markov-fdi diagnose` listening on a free loopback port, runs the bench as a zenoh
# client of it, then stops the diagnoser (SIGTERM) and prints its final totals and its
# whole-run CPU from /proc. DIAGNOSER_BIN=path runs another build of the diagnoser
# (e.g. an older one, for a before/after comparison with the same generator).
#
# --router: the default path as deployed — a `markov-fdi router` on the port, the
# diagnoser and the bench both its zenoh clients (three processes); the router's
# whole-run CPU is printed too.
set -euo pipefail
cd "$(dirname "$0")/.."
config=config/paper.toml
workers=()
router_mode=false
while [[ $# -gt 0 ]]; do
  case "$1" in
    --config) config=$2; shift 2 ;;
    --workers) workers=(--workers "$2"); shift 2 ;;
    --router) router_mode=true; shift ;;
    --) shift; break ;;
    *) echo "unknown option $1 (bench arguments go after --)" >&2; exit 2 ;;
  esac
done
source scripts/lib.sh
ensure_release_bin
model=$(model_for "$config")
port=$(free_port)
endpoint="tcp/127.0.0.1:$port"
log=$(mktemp)
router=
diag=
trap 'kill -TERM $diag $router 2>/dev/null || true; wait 2>/dev/null || true; rm -f "$log"' EXIT
if $router_mode; then
  $bin router --listen "$endpoint" 2> /dev/null &
  router=$!
  wait_listening "$port" 400 $router
  ${DIAGNOSER_BIN:-$bin} diagnose --config "$config" --model "$model" --mode client \
    --connect "$endpoint" "${workers[@]}" 2> "$log" &
  diag=$!
  # The bench waits for the diagnoser's liveliness token itself.
else
  ${DIAGNOSER_BIN:-$bin} diagnose --config "$config" --model "$model" --listen "$endpoint" \
    "${workers[@]}" 2> "$log" &
  diag=$!
  wait_listening "$port" 400 $diag || { cat "$log" >&2; exit 1; }
fi
$bin bench --config "$config" --model "$model" --mode client --connect "$endpoint" "$@"
cpu=$(cpu_of $diag)
rcpu=$([[ -n $router ]] && cpu_of $router || echo "")
kill -TERM $diag
wait $diag || true
tail -n 1 "$log" | CPU=$cpu RCPU=$rcpu python3 -c '
import json, os, sys
s = json.loads(sys.stdin.read())
plants = s.get("plants", {}).values()
processed = sum(p.get("processed", 0) for p in plants)
rejected = {}
for p in plants:
    for why, n in p.get("rejected", {}).items():
        rejected[why] = rejected.get(why, 0) + n
cpu = float(os.environ["CPU"])
per = lambda c: f" = {c * 1e6 / processed:.1f} us/sample (startup and idle included)" if processed else ""
why = f" {rejected}" if rejected else ""
print(f"diagnoser whole run: {processed} samples processed, {sum(rejected.values())} rejected{why}, process CPU {cpu:.2f} s" + per(cpu))
if os.environ["RCPU"]:
    r = float(os.environ["RCPU"])
    print(f"router whole run: process CPU {r:.2f} s" + per(r))
' || true
