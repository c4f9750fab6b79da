#!/usr/bin/env bash
# Soak test of the diagnoser: run it under a steady load from `markov-fdi bench` for a
# given time (default 10 min) and sample its resident memory and CPU from /proc every
# few seconds, so that flat RSS (no leak, no growth) can be shown.
#
#   scripts/soak.sh [--duration-s 600] [--interval-s 5] [--config FILE] [--out FILE.csv]
#                   [-- BENCH-ARGS...]
#
# Default load: the tiny config (scripts/bench_tiny.toml), 100 plants x 500 Hz in binary
# batches of 50 (50 000 samples/s). Everything stays on tcp/127.0.0.1. Prints the bench
# report, then RSS at the start of the second minute, at the end, min/max after the
# first minute, and the least-squares slope of RSS over the second half (KiB/min).
set -euo pipefail
cd "$(dirname "$0")/.."
duration=600
interval=5
config=scripts/bench_tiny.toml
out=target/soak-$(date +%Y%m%d-%H%M%S).csv
while [[ $# -gt 0 ]]; do
  case "$1" in
    --duration-s) duration=$2; shift 2 ;;
    --interval-s) interval=$2; shift 2 ;;
    --config) config=$2; shift 2 ;;
    --out) out=$2; shift 2 ;;
    --) shift; break ;;
    *) echo "unknown option $1 (bench arguments go after --)" >&2; exit 2 ;;
  esac
done
bench_args=("$@")
if [[ ${#bench_args[@]} -eq 0 ]]; then
  bench_args=(--plants 100 --rate-hz 500 --batch 50 --encoding binary)
fi
source scripts/lib.sh
ensure_release_bin
model=$(model_for "$config")
port=$(free_port)
log=$(mktemp)
$bin diagnose --config "$config" --model "$model" --listen "tcp/127.0.0.1:$port" 2> "$log" &
diag=$!
bench_pid=
cleanup() {
  [[ -n $bench_pid ]] && kill "$bench_pid" 2>/dev/null || true
  kill -TERM $diag 2>/dev/null || true
  wait $diag 2>/dev/null || true
  rm -f "$log"
}
trap cleanup EXIT
wait_listening "$port" 400 || true
report=$(mktemp)
$bin bench --config "$config" --model "$model" --mode client --connect "tcp/127.0.0.1:$port" \
  --duration-s "$duration" --no-push-timing "${bench_args[@]}" > "$report" 2>&1 &
bench_pid=$!
hz=$(getconf CLK_TCK)
echo "t_s,rss_kib,cpu_s" > "$out"
t0=$(date +%s.%N)
while kill -0 $bench_pid 2>/dev/null; do
  rss=$(awk '/^VmRSS:/ {print $2}' /proc/$diag/status)
  cpu=$(awk -v hz="$hz" '{ sub(/^.*\) /, ""); print ($12 + $13) / hz }' /proc/$diag/stat)
  t=$(echo "$(date +%s.%N) - $t0" | bc)
  echo "$t,$rss,$cpu" >> "$out"
  sleep "$interval"
done
wait $bench_pid || true
bench_pid=
cat "$report"
rm -f "$report"
echo "samples: $out"
python3 - "$out" <<'EOF'
import csv, sys
rows = [(float(r["t_s"]), int(r["rss_kib"]), float(r["cpu_s"])) for r in csv.DictReader(open(sys.argv[1]))]
if len(rows) < 4:
    sys.exit("too few samples")
warm = [r for r in rows if r[0] >= 60] or rows[len(rows) // 4:]
half = rows[len(rows) // 2:]
n = len(half)
mt = sum(r[0] for r in half) / n
mr = sum(r[1] for r in half) / n
var = sum((r[0] - mt) ** 2 for r in half)
slope = sum((r[0] - mt) * (r[1] - mr) for r in half) / var * 60 if var > 0 else 0.0
print(f"RSS after warm-up: first {warm[0][1] / 1024:.1f} MiB, last {rows[-1][1] / 1024:.1f} MiB, "
      f"min {min(r[1] for r in warm) / 1024:.1f}, max {max(r[1] for r in warm) / 1024:.1f} MiB; "
      f"slope over the second half {slope:+.1f} KiB/min; "
      f"diagnoser CPU {rows[-1][2] - rows[0][2]:.1f} s over {rows[-1][0] - rows[0][0]:.0f} s")
EOF
