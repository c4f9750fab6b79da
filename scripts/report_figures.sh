#!/usr/bin/env bash
# The report figures of the README (section Pictures and dashboard). The demo's fault
# schedule (paper plant, delta = 0, 0.2, 0.35, 0 over 4 x 200 samples, seed 0) with output
# noise of std $1 (default 0.003), simulated and replayed offline — `simulate` and
# `replay`, not the live demo, so that the figures do not depend on the machine's load —
# then `markov-fdi report` with curves thinned to 600 points. Two figures are copied to
# docs/figures/: Fig. 8 (report-delta.svg) and the detection statistics
# (report-detection.svg); the whole report stays in target/report-figures/report/.
# Debug build (the one the tests use), run under nice; about a minute when built.
#   bash scripts/report_figures.sh [NOISE_STD]
set -euo pipefail
cd "$(dirname "$0")/.."
noise=${1:-0.003}
cargo build --quiet --bin markov-fdi
bin=target/debug/markov-fdi
out=target/report-figures
mkdir -p "$out" docs/figures
# The shipped config with output noise (detection is calibrated for it, the network
# trained on it) and the demo's schedule.
config=$out/config.toml
# Both the plant's noise and the SBT windows' ([training] measurement_std): a network
# trained on noise-free windows is lost on noisy ones (README, Pictures).
"$bin" print-config | sed "s/^measurement_std = 0.0\( .*\)\?$/measurement_std = $noise\1/" > "$config"
[ "$(grep -c "^measurement_std = $noise" "$config")" = 2 ]
cat >> "$config" <<'EOF'

[[schedule]]
fault = "a_row1"
start = 200
end = 400
delta = 0.2

[[schedule]]
fault = "a_row1"
start = 400
end = 600
delta = 0.35
EOF
nice "$bin" train --config "$config" --out "$out/model.json" --quiet > /dev/null
nice "$bin" simulate --config "$config" --samples 800 --out "$out/data.txt"
nice "$bin" replay --config "$config" --model "$out/model.json" --data "$out/data.txt" \
  > "$out/run.jsonl"
# replay prints estimates only: the truth is appended as truth lines (any order works).
for kd in 0:0.0 200:0.2 400:0.35 600:0.0; do
  echo "{\"truth\":{\"k\":${kd%%:*},\"deltas\":{\"a_row1\":${kd##*:}}}}" >> "$out/run.jsonl"
done
nice "$bin" report --from "$out/run.jsonl" --config "$config" --model "$out/model.json" \
  --max-points 600 --out "$out/report"
cp "$out/report/delta.svg" docs/figures/report-delta.svg
cp "$out/report/detection.svg" docs/figures/report-detection.svg
ls -l docs/figures/report-delta.svg docs/figures/report-detection.svg
