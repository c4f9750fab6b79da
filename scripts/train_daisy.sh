#!/usr/bin/env bash
# `train` at real plant sizes, timed, and the false-alarm rate it calibrated, measured:
# per multi-output DaISy record (evaporator 3x3, glassfurnace 3x6) commission the first
# half (as scripts/commission_daisy.sh), train the commissioned config (each stage's count
# and time on stderr), then simulate a held-out healthy stream of the commissioned model
# with its noise (a seed the calibration never used), replay it through the estimator and
# count the alarms raised: ARL0 measured = windows / raises, against the configured
# target. Reads ../shared/data/daisy in place. Release build; with the default 100000
# held-out samples about 25 minutes on 2 cores (the replays dominate: one tracked window
# per sample, the two records side by side).
#   bash scripts/train_daisy.sh [DAISY_DIR] [HELDOUT_SAMPLES]
set -euo pipefail
cd "$(dirname "$0")/.."
daisy=${1:-../shared/data/daisy}
heldout=${2:-100000}
cargo build --quiet --release --bin markov-fdi
bin=target/release/markov-fdi
out=target/train-daisy
mkdir -p "$out"
# name file inputs outputs columns rows(first half)
records="
evaporator evaporator.dat 3 3 0,1,2,3,4,5 3152
glassfurnace glassfurnace.dat 3 6 1,2,3,4,5,6,7,8,9 623
"
while read -r name file m l cols rows; do
    [ -n "$name" ] || continue
    "$bin" commission --data "$daisy/$file" --inputs "$m" --outputs "$l" --columns "$cols" \
        --rows "$rows" --out "$out/$name.toml" >"$out/$name.commission.json" 2>"$out/$name.commission.err"
    start=$(date +%s.%N)
    "$bin" train --config "$out/$name.toml" --out "$out/$name.model.json" \
        >"$out/$name.train.json" 2>"$out/$name.train.err"
    end=$(date +%s.%N)
    printf '%s: train %.1f s wall\n' "$name" "$(echo "$end - $start" | bc)"
    grep -v '^fault' "$out/$name.train.err" | sed 's/^/  /'
    "$bin" simulate --config "$out/$name.toml" --samples "$heldout" --seed 424242 \
        --out "$out/$name.heldout.dat"
done <<< "$records"
count() {
    local name=$1
    "$bin" replay --config "$out/$name.toml" --model "$out/$name.model.json" \
        --data "$out/$name.heldout.dat" | python3 -c '
import json, sys, tomllib
name, config = sys.argv[1:]
target = tomllib.load(open(config, "rb"))["detection"]["mean_samples_between_false_alarms"]
windows, ids, last = 0, set(), None
for line in sys.stdin:
    e = json.loads(line)
    if e.get("score") is not None:
        windows += 1
    a = e.get("alarm_id")
    if a is not None and a != last:
        ids.add(a)
    last = a
raises = len(ids)
arl = windows / raises if raises else float("inf")
print(f"{name}: {raises} false alarms in {windows} held-out healthy windows: ARL0 {arl:.0f}"
      f" (target {target:.0f}, ratio {arl / target:.2f})")
' "$name" "$out/$name.toml"
}
while read -r name _; do
    [ -n "$name" ] || continue
    count "$name" >"$out/$name.arl" &
done <<< "$records"
wait
cat "$out"/*.arl
