#!/usr/bin/env bash
# The detection figures of the README (section Detection): the measured mean run length
# between false alarms (ARL0) for targets 1e4, 1e5, 1e6 and the detection delays at
# ARL0 = 1e6 against the per-window rule, paper plant, sigma = 0.01, j = 100.
# Release build, run under nice (the VM is shared); about 3 minutes on 2 cores.
#   bash scripts/detection_figures.sh [ARL_SAMPLES] [DELAY_SEEDS]
set -euo pipefail
cd "$(dirname "$0")/.."
samples=${1:-10000000}
seeds=${2:-100}
cargo build --release --example detection_figures
bin=target/release/examples/detection_figures
echo "## ARL0 ($samples healthy samples)"
nice "$bin" arl "$samples"
echo "## Delays ($seeds seeds per delta)"
nice "$bin" delay "$seeds"
