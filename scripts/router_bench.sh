#!/usr/bin/env bash
# The default path as deployed: a zenoh router, a diagnoser and the `bench` load
# generator (the plants) as three processes on this machine, the diagnoser and the
# generator both zenoh clients of the router on tcp/127.0.0.1. Prints the bench table
# (its diagnoser CPU columns come from the diagnoser's own status) and each process's
# CPU per message over the whole run.
#
#   scripts/router_bench.sh [--config FILE] [--workers N] -- BENCH-ARGS...
#   e.g. scripts/router_bench.sh -- --plants 100 --sweep 200,300,400,600 --duration-s 5
#
# DIAGNOSER_BIN=path runs another build of the diagnoser (router and generator stay).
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
$bin router --listen "tcp/127.0.0.1:$port" 2> /dev/null &
router=$!
trap 'kill -TERM $diag $router 2>/dev/null || true; wait 2>/dev/null || true; rm -f "$log"' EXIT
for _ in $(seq 400); do
  (exec 3<>"/dev/tcp/127.0.0.1/$port") 2>/dev/null && break
  sleep 0.05
done
${DIAGNOSER_BIN:-$bin} diagnose --config "$config" --model "$model" --mode client \
  --connect "tcp/127.0.0.1:$port" "${workers[@]}" 2> "$log" &
diag=$!
# The generator waits for the diagnoser's liveliness token itself.
$bin bench --config "$config" --model "$model" --mode client --connect "tcp/127.0.0.1:$port" "$@" | tee "$log.bench"
cpu_of() { awk -v hz="$(getconf CLK_TCK)" '{ sub(/^.*\) /, ""); print ($12 + $13) / hz }' "/proc/$1/stat"; }
dcpu=$(cpu_of $diag)
rcpu=$(cpu_of $router)
kill -TERM $diag
wait $diag || true
tail -n 1 "$log" | DCPU=$dcpu RCPU=$rcpu python3 -c '
import json, os, sys
s = json.loads(sys.stdin.read())
plants = s.get("plants", {}).values()
processed = sum(p.get("processed", 0) for p in plants)
rejected = {}
for p in plants:
    for why, n in p.get("rejected", {}).items():
        rejected[why] = rejected.get(why, 0) + n
d, r = float(os.environ["DCPU"]), float(os.environ["RCPU"])
print(f"whole run: {processed} samples processed; diagnoser CPU {d:.2f} s, router CPU {r:.2f} s"
      + (f" = {d * 1e6 / processed:.1f} and {r * 1e6 / processed:.1f} us per sample (start-up and idle included)" if processed else "")
      + f"; rejected by the diagnoser: {rejected or 0}")
' || true
rm -f "$log.bench"
