#!/usr/bin/env bash
# Overload figures: a separate diagnoser process (scripts/bench_external.sh), 100 plants
# of the paper config, one-sample JSON, the default latency budget (100 ms, counted from
# each sample's publication time stamp). Three trials in a row on one diagnoser: RATE Hz
# per plant, then 2×RATE, then RATE again (recovery). Prints one Markdown row per trial.
#
#   scripts/overload_figures.sh [RATE]     (default 600: 60 000 samples/s offered, near
#                                           the capacity of this 2-core VM; 2× = 120 000)
# Raw report: target/service-figures/overload.json
set -euo pipefail
cd "$(dirname "$0")/.."
rate=${1:-600}
out=target/service-figures
mkdir -p "$out"
cargo build --release --quiet
scripts/bench_external.sh --config config/paper.toml -- --json --plants 100 \
  --sweep "$rate,$((rate * 2)),$rate" --duration-s 10 --grace-s 5 --no-push-timing \
  2> /dev/null | sed -n '/^{/,/^}/p' > "$out/overload.json"
python3 - "$out/overload.json" <<'PY'
import json, sys
r = json.load(open(sys.argv[1]))
print("| trial | offered/s | published/s | estimated/s | without estimate | shed (late + queue_full) | unsent | p50 ms | p99 ms | max ms | diagnoser RSS MB | all accounted |")
print("|---|---|---|---|---|---|---|---|---|---|---|---|")
for i, t in enumerate(r["trials"]):
    lat, d = t["latency"], t["diagnoser"]
    name = ["load", "2× load", "load again"][i] if i < 3 else str(i)
    print(f"| {name} | {t['offered_per_s']:.0f} | {t['published'] / t['publish_s']:.0f} "
          f"| {t['sustained_per_s']:.0f} | {t['lost']} | {d['rejected']} | {d['unsent']} "
          f"| {lat['p50_us'] / 1e3:.1f} "
          f"| {lat['p99_us'] / 1e3:.1f} | {lat['max_us'] / 1e3:.1f} "
          f"| {d['rss_bytes'] / 2**20:.1f} | {d['accounted']} |")
PY
