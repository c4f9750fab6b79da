#!/usr/bin/env bash
# Instruction counts of a diagnoser under a small bench load (valgrind's callgrind:
# reproducible on a loaded machine, user space only — the kernel's share, context
# switches and wake-ups, is not counted). Prints the instructions per processed sample
# in total, inside Estimator::push, and outside it, plus the largest zenoh items.
#
#   scripts/callgrind_diagnoser.sh [--config FILE] -- BENCH-ARGS...
#   e.g. scripts/callgrind_diagnoser.sh -- --plants 10 --rate-hz 50 --duration-s 10
#        scripts/callgrind_diagnoser.sh -- --plants 10 --rate-hz 100 --batch 50 --encoding binary --duration-s 10
#
# The diagnoser runs ~50x slower under valgrind: keep the load small (it must keep up,
# or the counts include the backlog's bookkeeping). The totals include start-up.
set -euo pipefail
cd "$(dirname "$0")/.."
config=scripts/bench_tiny.toml
while [[ $# -gt 0 ]]; do
  case "$1" in
    --config) config=$2; shift 2 ;;
    --) shift; break ;;
    *) echo "unknown option $1" >&2; exit 2 ;;
  esac
done
source scripts/lib.sh
ensure_release_bin
mkdir -p target/profiles
model=$(model_for "$config")
port=$(free_port)
out=target/profiles/callgrind-$(date +%H%M%S).out
valgrind --tool=callgrind --callgrind-out-file="$out" \
  $bin diagnose --config "$config" --model "$model" --listen "tcp/127.0.0.1:$port" 2> /dev/null &
diag=$!
trap 'kill -TERM $diag 2>/dev/null || true; wait $diag 2>/dev/null || true' EXIT
wait_listening "$port" 1200 || true
$bin bench --config "$config" --model "$model" --mode client --connect "tcp/127.0.0.1:$port" \
  --no-push-timing --grace-s 10 "$@" 2>&1 | grep -E '^\|'
kill -TERM $diag
wait $diag || true
trap - EXIT
callgrind_annotate --inclusive=yes "$out" 2> /dev/null > "$out.txt"
python3 - "$out.txt" <<'EOF'
import re, sys
total = push = 0
items = {}
for line in open(sys.argv[1]):
    m = re.match(r"\s*([\d,]+) \([ \d.]+%\)\s+(.*)", line)
    if not m:
        continue
    n, what = int(m.group(1).replace(",", "")), m.group(2)
    if "PROGRAM TOTALS" in what:
        total = n
    elif "Estimator::push " in what and not push:
        push = n
    for key in ["route_data", "Session::resolve_put", "read_messages", "Resource::get_matches",
                "alloc_zeroed", "IoDecoder::decode", "serde_json"]:
        if key in what and key not in items:
            items[key] = n
print(f"instructions: total {total:,}, in Estimator::push {push:,}, outside {total - push:,}")
print("largest items (inclusive):", ", ".join(f"{k} {v:,}" for k, v in items.items()))
print("divide by the samples processed (the bench's 'estimated') for per-sample figures")
EOF
echo "annotated: $out.txt"
