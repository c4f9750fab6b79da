#!/usr/bin/env bash
# The report figures of the README (section Pictures and dashboard): the demo's run
# (paper plant, delta = 0, 0.2, 0.35, 0 over 4 x 200 samples, noise-free), reported by
# `markov-fdi report` with curves thinned to 600 points, and two of its figures copied to
# docs/figures/: Fig. 8 (demo-delta.svg) and the detection statistics (demo-detection.svg).
# The whole report (all figures and index.html) stays in target/report-figures/.
# Debug build (the one the tests use), run under nice; well under a minute when built.
#   bash scripts/report_figures.sh
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --quiet --bin markov-fdi
bin=target/debug/markov-fdi
out=target/report-figures
mkdir -p "$out" docs/figures
nice "$bin" train --config config/paper.toml --out "$out/model.json" --quiet > /dev/null
# The demo writes its run (run.jsonl: the schedule as truth lines, estimates, alarms) and
# its own report into --report.
nice "$bin" demo --rate-hz 2000 --model "$out/model.json" --report "$out/demo" 2> /dev/null
nice "$bin" report --from "$out/demo/run.jsonl" --model "$out/model.json" \
  --max-points 600 --out "$out/report"
cp "$out/report/delta.svg" docs/figures/demo-delta.svg
cp "$out/report/detection.svg" docs/figures/demo-detection.svg
ls -l docs/figures/demo-delta.svg docs/figures/demo-detection.svg
