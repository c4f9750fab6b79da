#!/usr/bin/env bash
# An alarm storm and what the journal costs in it: P plants (default 1 000) at R Hz
# (default 10, 10 000 one-sample JSON messages/s) whose fault starts at the same sample
# and ends at the same later sample, so that every plant raises, updates and clears at
# once. The bench's in-process diagnoser (2 workers) runs without a journal, with one
# (synchronous=NORMAL, the default) and with --journal-full-sync (an fsync per alarm),
# interleaved, --repeats times. Per run: sustained rate, lost, p50 / p99 / max latency
# of the estimates over the whole run, alarms published, journal entries written, the
# journal's size on disk (file + WAL).
#
#   scripts/alarm_storm.sh [--plants P] [--rate-hz R] [--seconds S] [--repeats N]
#
# Prints one markdown row per run.
set -euo pipefail
cd "$(dirname "$0")/.."
plants=1000
rate=10
seconds=25
repeats=2
while [[ $# -gt 0 ]]; do
  case "$1" in
    --plants) plants=$2; shift 2 ;;
    --rate-hz) rate=$2; shift 2 ;;
    --seconds) seconds=$2; shift 2 ;;
    --repeats) repeats=$2; shift 2 ;;
    *) echo "unknown argument $1" >&2; exit 2 ;;
  esac
done
source scripts/lib.sh
ensure_release_bin
out=target/alarm-storm
mkdir -p "$out"
# The fault from 30 % to 70 % of the run: healthy windows first, a raise storm, the
# updates once the windows hold post-change data, a clear storm.
start=$(python3 -c "print(int($rate * $seconds * 0.3))")
end=$(python3 -c "print(int($rate * $seconds * 0.7))")
config=$out/storm.toml
{
  cat config/paper.toml
  printf '\n[[schedule]]\nfault = "a_row1"\nstart = %d\nend = %d\ndelta = 0.2\n' "$start" "$end"
} > "$config"
model=$(model_for config/paper.toml)

echo "| journal | offered/s | sustained/s | lost | p50 ms | p99 ms | max ms | alarms | journal entries | journal on disk |"
echo "|---|---|---|---|---|---|---|---|---|---|"
for r in $(seq "$repeats"); do
  for variant in none normal full; do
    journal=$out/journal-$variant-$r.sqlite
    rm -f "$journal" "$journal-wal" "$journal-shm"
    extra=()
    case $variant in
      normal) extra=(--journal "$journal") ;;
      full) extra=(--journal "$journal" --journal-full-sync) ;;
    esac
    json=$($bin bench --in-process --config "$config" --model "$model" --plants "$plants" \
      --rate-hz "$rate" --duration-s "$seconds" --grace-s 5 --no-push-timing --json \
      --workers 2 "${extra[@]}" 2>> "$out/bench.log")
    size=-
    if [[ -f $journal ]]; then
      size=$(du -cb "$journal"* | tail -1 | cut -f1)
    fi
    python3 - "$variant" "$size" <<PY
import json, sys
variant, size = sys.argv[1], sys.argv[2]
r = json.loads('''$json''')
t = r["trials"][0]
lat = t["latency"]
d = t["diagnoser"]
offered = t.get("offered_per_s") or t.get("rate_per_s")
disk = "-" if size == "-" else f"{int(size) / 1e6:.2f} MB"
print(f"| {variant} | {t['offered_per_s']:.0f} | {t['sustained_per_s']:.0f} | {t['lost']} | "
      f"{lat['p50_us'] / 1e3:.2f} | {lat['p99_us'] / 1e3:.2f} | {lat['max_us'] / 1e3:.2f} | "
      f"{d['alarms']} | {d['journal_written'] if d['journal_written'] is not None else '-'} | {disk} |")
PY
  done
done
