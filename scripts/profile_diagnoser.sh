#!/usr/bin/env bash
# CPU profile of a separate diagnoser process under a bench load, split into the
# numeric core (Estimator::push and what it calls) and everything else (the service:
# zenoh, decode, routing, encode, the kernel's share of all of it). perf samples CPU
# time only while a thread runs, so the split is not inflated by preemption the way a
# wall-clock timer around push is on a loaded machine.
#
#   scripts/profile_diagnoser.sh [--config FILE] [--seconds S] -- BENCH-ARGS...
#   e.g. scripts/profile_diagnoser.sh -- --plants 100 --rate-hz 500 --batch 50 --encoding binary
#
# Needs perf. Prints the bench table, the top symbols, and the split: samples in the
# core, samples elsewhere, and per processed sample the CPU µs outside push
# (process CPU over the profile window × share outside the core / samples processed).
set -euo pipefail
cd "$(dirname "$0")/.."
config=scripts/bench_tiny.toml
seconds=4
while [[ $# -gt 0 ]]; do
  case "$1" in
    --config) config=$2; shift 2 ;;
    --seconds) seconds=$2; shift 2 ;;
    --) shift; break ;;
    *) echo "unknown option $1" >&2; exit 2 ;;
  esac
done
source scripts/lib.sh
ensure_release_bin
mkdir -p target/profiles
model=$(model_for "$config")
port=$(free_port)
data=target/profiles/diagnoser-$(date +%H%M%S).perf
$bin diagnose --config "$config" --model "$model" --listen "tcp/127.0.0.1:$port" 2> /dev/null &
diag=$!
trap 'kill -TERM $diag 2>/dev/null || true; wait $diag 2>/dev/null || true' EXIT
wait_listening "$port" 400 || true
$bin bench --config "$config" --model "$model" --mode client --connect "tcp/127.0.0.1:$port" \
  --no-push-timing --duration-s $((seconds + 4)) "$@" > target/profiles/bench.out 2>&1 &
bench=$!
sleep 2
cpu0=$(cpu_of $diag)
perf record -F 1999 -p $diag -o "$data" -- sleep "$seconds" > /dev/null 2>&1
cpu1=$(cpu_of $diag)
wait $bench || true
grep -E '^\|' target/profiles/bench.out
rate=$(python3 - target/profiles/bench.out <<'EOF'
import re, sys
rows = [l for l in open(sys.argv[1]) if re.match(r"^\| \d", l)]
print(rows[0].split("|")[7].strip() if rows else "0")  # sustained/s
EOF
)
perf report -i "$data" --no-children --sort dso,sym --stdio 2> /dev/null | grep -E '^ +[0-9.]+%' > "$data.txt"
echo "top symbols:"
head -15 "$data.txt"
python3 - "$data.txt" "$cpu0" "$cpu1" "$seconds" "$rate" <<'EOF'
import re, sys
path, cpu0, cpu1, seconds, rate = sys.argv[1], float(sys.argv[2]), float(sys.argv[3]), float(sys.argv[4]), float(sys.argv[5])
core = other = 0.0
for line in open(path):
    m = re.match(r"\s+([0-9.]+)%\s+(\S+)\s+\[(.)\]\s+(.*)", line)
    if not m:
        continue
    pct, dso, _, sym = float(m.group(1)), m.group(2), m.group(3), m.group(4)
    # The numeric core: markov_fdi outside its service module, and libm.
    if dso.startswith("libm") or ("markov_fdi::" in sym and "markov_fdi::service::" not in sym):
        core += pct
    else:
        other += pct
cpu = cpu1 - cpu0
samples = rate * seconds
print(f"profile: {core:.1f} % in the numeric core, {other:.1f} % elsewhere; process CPU {cpu:.2f} s over {seconds:.0f} s at ~{rate:.0f} samples/s")
if samples > 0:
    print(f"per sample: {cpu * 1e6 / samples:.1f} µs CPU, of which {cpu * 1e6 * core / (core + other) / samples:.1f} in the core "
          f"and {cpu * 1e6 * other / (core + other) / samples:.1f} outside Estimator::push")
EOF
