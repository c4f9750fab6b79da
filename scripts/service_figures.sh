#!/usr/bin/env bash
# The service performance figures: each series runs `markov-fdi bench` against a fresh
# separate diagnoser process (scripts/bench_external.sh) REPEAT times and prints, per
# rate, the median and the min–max over the repeats. The machine is shared: repeat, and
# read the medians.
#
#   scripts/service_figures.sh [REPEAT] [SERIES...]     (default: 3, all series)
#   series: json tiny per-sample JSON, 100 plants, 100–300 Hz
#           binary tiny binary batches of 50, 100 plants, 250–1000 Hz
#           jsonbatch tiny JSON batches of 50, 100 plants, 250–750 Hz
#           paper paper config, per-sample JSON and binary batches of 50 (rates for a
#                 push of ~60 µs)
#           paper-fast paper config at the rates a push of ~5 µs carries
# Raw reports: target/service-figures/<series>-<n>.json
set -euo pipefail
cd "$(dirname "$0")/.."
repeat=${1:-3}
shift || true
series=("$@")
[[ ${#series[@]} -gt 0 ]] || series=(json binary jsonbatch paper paper-fast)
out=target/service-figures
mkdir -p "$out"
cargo build --release --quiet
run() { # name config bench-args...
  local name=$1 config=$2
  shift 2
  for n in $(seq "$repeat"); do
    echo "== $name run $n/$repeat (load average $(cut -d' ' -f1 /proc/loadavg))" >&2
    scripts/bench_external.sh --config "$config" -- --json --duration-s 5 --grace-s 3 "$@" \
      2> /dev/null | sed -n '/^{/,/^}/p' > "$out/$name-$n.json"
  done
  python3 - "$out" "$name" "$repeat" <<'EOF'
import json, statistics, sys
out, name, repeat = sys.argv[1], sys.argv[2], int(sys.argv[3])
runs = [json.load(open(f"{out}/{name}-{n}.json")) for n in range(1, repeat + 1)]
print(f"\n### {name} ({runs[0]['encoding']}, {repeat} runs; median [min–max])")
push = [r["push_us_median"] for r in runs if r.get("push_us_median")]
if push:
    print(f"Estimator::push alone: median {statistics.median(push):.2f} µs/sample")
print("| plants | rate Hz | batch | offered/s | sustained/s | lost | p50 ms | p99 ms | p99.9 ms | diagnoser CPU µs/sample | in push | outside push | generator µs/sample | RSS MB | all accounted |")
print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
def cell(vals, fmt):
    vals = [v for v in vals if v is not None]
    if not vals:
        return "-"
    m = statistics.median(vals)
    return f"{m:{fmt}} [{min(vals):{fmt}}–{max(vals):{fmt}}]" if len(vals) > 1 else f"{m:{fmt}}"
for i, t0 in enumerate(runs[0]["trials"]):
    ts = [r["trials"][i] for r in runs if i < len(r["trials"])]
    d = [t["diagnoser"] for t in ts]
    gen = [t["generator_cpu_s"] * 1e6 / t["published"] if t.get("generator_cpu_s") and t["published"] else None for t in ts]
    print("| " + " | ".join([
        str(t0["plants"]), f"{t0['rate_hz']:g}", str(t0["batch"]), f"{t0['offered_per_s']:.0f}",
        cell([t["sustained_per_s"] for t in ts], ".0f"),
        cell([t["lost"] for t in ts], ".0f"),
        cell([t["latency"]["p50_us"] / 1e3 for t in ts], ".2f"),
        cell([t["latency"]["p99_us"] / 1e3 for t in ts], ".2f"),
        cell([t["latency"]["p999_us"] / 1e3 for t in ts], ".2f"),
        cell([x["cpu_us_per_sample"] for x in d], ".1f"),
        cell([x["push_us_per_sample"] for x in d], ".1f"),
        cell([x["outside_push_us_per_sample"] for x in d], ".1f"),
        cell(gen, ".1f"),
        cell([x["rss_bytes"] / 1048576 if x["rss_bytes"] else None for x in d], ".1f"),
        "yes" if all(x["accounted"] for x in d) else "NO",
    ]) + " |")
EOF
}
for s in "${series[@]}"; do
  case "$s" in
    json) run json scripts/bench_tiny.toml --plants 100 --sweep 100,200,250,300 ;;
    binary) run binary scripts/bench_tiny.toml --plants 100 --batch 50 --encoding binary --sweep 250,500,750,1000 ;;
    jsonbatch) run jsonbatch scripts/bench_tiny.toml --plants 100 --batch 50 --sweep 250,500,750 ;;
    paper)
      run paper-json config/paper.toml --plants 100 --sweep 50,100,150
      run paper-binary config/paper.toml --plants 100 --batch 50 --encoding binary --sweep 100,150,200
      ;;
    paper-fast)
      run paper-fast-json config/paper.toml --plants 100 --sweep 100,200,300,400
      run paper-fast-binary config/paper.toml --plants 100 --batch 50 --encoding binary --sweep 250,500,750,1000
      ;;
    *) echo "unknown series $s" >&2; exit 2 ;;
  esac
done
