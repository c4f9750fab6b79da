#!/usr/bin/env python3
"""Tracked against batch identification on a record: the Markov parameters of every
sliding window, both ways, and their relative difference per window
(max |h_tracked − h_batch| / max |h_batch| over h_0..h_markov).

    python3 scripts/tracked_vs_batch.py evaporator     # or glassfurnace
    python3 scripts/tracked_vs_batch.py evaporator --guard-rate 1   # no guard vectors
    MARKOV_FDI=target/release/markov-fdi python3 scripts/tracked_vs_batch.py evaporator

Runs `markov-fdi identify --sliding --timing` twice (further arguments go to the tracked
run) (no NumPy needed) with the
commissioned sizes of docs/performance.md, prints the per-window time and steps of
each run and the median, p90, p99 and max of the difference.
"""
import json
import os
import subprocess
import sys

RECORDS = {
    "evaporator": ["--inputs", "3", "--outputs", "3", "--rows", "800", "--window", "427"],
    "glassfurnace": ["--columns", "1-9", "--inputs", "3", "--outputs", "6", "--rows", "500",
                     "--window", "177"],
}


def run(binary, record, extra):
    data = os.path.join(os.path.dirname(__file__), "..", "..", "shared", "data", "daisy",
                        record + ".dat")
    cmd = [binary, "identify", "--sliding", "--timing", "--remove-mean", "--block-rows", "14",
           "--order", "7", "--markov", "8", "--data", data] + RECORDS[record] + extra
    done = subprocess.run(cmd, check=True, capture_output=True, text=True)
    windows, summary = {}, None
    for line in (done.stdout + done.stderr).splitlines():
        if not line.startswith("{"):
            continue
        obj = json.loads(line)
        if "markov" in obj:
            windows[obj["k"]] = obj["markov"]
        elif "windows" in obj:
            summary = obj
    return windows, summary


def flat(h):
    return [x for block in h for row in block for x in row]


def main():
    record = sys.argv[1] if len(sys.argv) > 1 else "evaporator"
    binary = os.environ.get("MARKOV_FDI", "target/release/markov-fdi")
    tracked, ts = run(binary, record, sys.argv[2:])
    batch, bs = run(binary, record, ["--path", "batch"])
    diffs = []
    for k, h in tracked.items():
        hb = batch.get(k)
        if hb is None:
            continue
        a, b = flat(h), flat(hb)
        scale = max(abs(x) for x in b) or 1.0
        diffs.append(max(abs(x - y) for x, y in zip(a, b)) / scale)
    diffs.sort()
    q = lambda p: diffs[min(len(diffs) - 1, int(p * len(diffs)))]
    print(f"{record}: tracked {ts['identify_ns_per_window'] / 1e6:.2f} ms/window, "
          f"{ts['steps_per_tracked_window']:.2f} steps, {ts['tracked']} tracked / "
          f"{ts['batch']} batch; batch path {bs['identify_ns_per_window'] / 1e6:.2f} ms/window")
    print(f"relative difference over {len(diffs)} windows: median {q(0.5):.1e}, "
          f"p90 {q(0.9):.1e}, p99 {q(0.99):.1e}, max {diffs[-1]:.1e}")


if __name__ == "__main__":
    main()
