#!/usr/bin/env bash
# One DaISy record, end to end, with one command: commission its first half, train on the
# same half (`--calibration-data`), then replay its second half through the recorded plant
# and the estimator (`replay --schedule`: the code of `plant --data` and `diagnose`), once
# healthy and once per fault from the second half's middle — a sensor gain on one output
# and an actuator gain on one input, each of every size in DELTAS — and draw a report per
# run. Writes OUT/summary.md (one table row per run: false alarms, detection delay, the
# last window's and the accumulated δ̂ ± stderr, isolation) and OUT/<run>/index.html.
# Reads ../shared/data/daisy in place (research-use data, not copied).
#   bash scripts/daisy_run.sh RECORD [DAISY_DIR]
#   RECORD: evaporator | glassfurnace | cstr | thermic_res_wall | winding | dryer
#   env DELTAS="0.1 0.3" (sizes), SENSOR=sensor_yK / ACTUATOR=actuator_uK (default: the
#   kept direction of each kind that one window resolves best), METHOD=po-moesp
#   (`commission --method`, default intersection), OUT (default target/daisy-run/RECORD,
#   target/daisy-run/RECORD-po-moesp with METHOD=po-moesp).
# Release build; measured on 2 cores when built: evaporator 4.5 minutes (commission 1.5,
# train 1.5, five replays 1.5), glassfurnace 3, cstr 2.
set -euo pipefail
cd "$(dirname "$0")/.."
record=${1:?usage: daisy_run.sh RECORD [DAISY_DIR]}
daisy=${2:-../shared/data/daisy}
deltas=${DELTAS:-0.1 0.3}
method=${METHOD:-intersection}
if [ "$method" = intersection ]; then
    out=${OUT:-target/daisy-run/$record}
else
    out=${OUT:-target/daisy-run/$record-$method}
fi
# name file inputs outputs columns rows(first half) rows(second half)
line=$(awk -v r="$record" '$1 == r' <<'EOF'
evaporator evaporator.dat 3 3 0,1,2,3,4,5 3152 3153
glassfurnace glassfurnace.dat 3 6 1,2,3,4,5,6,7,8,9 623 624
cstr cstr.dat 1 2 1,2,3 3750 3750
thermic_res_wall thermic_res_wall.dat 2 1 0,1,2 840 840
winding winding.dat 5 2 0,1,2,3,4,5,6 1250 1250
dryer dryer.dat 1 1 0,1 500 500
EOF
)
[ -n "$line" ] || { echo "unknown record '$record'" >&2; exit 2; }
read -r _ file m l cols half rest <<<"$line"
data=$daisy/$file
[ -f "$data" ] || { echo "no record $data" >&2; exit 2; }
cargo build --quiet --release --bin markov-fdi
bin=target/release/markov-fdi
mkdir -p "$out"
echo "commission $record on rows 1-$half" >&2
"$bin" commission --data "$data" --inputs "$m" --outputs "$l" --columns "$cols" \
    --rows "$half" --name "$record" --method "$method" --out "$out/config.toml" \
    >"$out/commission.json" 2>"$out/commission.err"
echo "train on the same rows" >&2
"$bin" train --config "$out/config.toml" --out "$out/model.json" --quiet \
    --calibration-data "$data" --columns "$cols" --rows "$half" >"$out/train.json" \
    2>"$out/train.err"
start=$((rest / 2))
# The runs: healthy, then per size the sensor and the actuator fault from `start`.
runs=$(python3 - "$out/commission.json" "${SENSOR:-}" "${ACTUATOR:-}" "$deltas" <<'EOF'
import json, sys
c = json.load(open(sys.argv[1]))
sensor, actuator, deltas = sys.argv[2], sys.argv[3], sys.argv[4].split()
w = next(w for w in c["windows"] if w["columns"] == c["columns"])
fig = dict(zip(c["directions"], w["resolvable"]))
def best(prefix):
    kept = [d for d in c["faults"] if d.startswith(prefix)]
    return min(kept, key=lambda d: fig[d]) if kept else ""
sensor = sensor or best("sensor_")
actuator = actuator or best("actuator_")
print("healthy - 0")
for d in deltas:
    for name in (sensor, actuator):
        if name:
            print(f"{name}_{d} {name} {d}")
EOF
)
pids=()
while read -r run fault delta; do
    mkdir -p "$out/$run"
    cp "$out/config.toml" "$out/$run/config.toml"
    if [ "$fault" != - ]; then
        printf '\n[[schedule]]\nfault = "%s"\nstart = %s\ndelta = %s\n' "$fault" "$start" "$delta" \
            >>"$out/$run/config.toml"
    fi
    echo "replay rows $((half + 1))-$((half + rest)): $run" >&2
    "$bin" replay --schedule --config "$out/$run/config.toml" --model "$out/model.json" \
        --data "$data" --columns "$cols" --skip-rows "$half" >"$out/$run/run.jsonl" &
    pids+=($!)
    # Two at a time (two cores).
    if [ ${#pids[@]} -ge 2 ]; then wait "${pids[0]}"; pids=("${pids[@]:1}"); fi
done <<<"$runs"
for p in "${pids[@]}"; do wait "$p"; done
while read -r run _ _; do
    "$bin" report --from "$out/$run/run.jsonl" --model "$out/model.json" \
        --config "$out/$run/config.toml" --out "$out/$run" >/dev/null 2>"$out/$run/report.err"
done <<<"$runs"
python3 - "$out" "$record" "$half" "$rest" "$start" <<'EOF' | tee "$out/summary.md"
import json, os, sys
out, record, half, rest, start = sys.argv[1], sys.argv[2], *map(int, sys.argv[3:])
c = json.load(open(f"{out}/commission.json"))
t = json.load(open(f"{out}/train.json"))
arl0 = t["sequential"]["mean_samples_between_false_alarms"]
print(f"{record}: commissioned on rows 1-{half} (n = {c['n']}, j = {c['columns']}, "
      f"T = {c['window_samples']}), trained with calibration {t['calibration']['source']}; "
      f"second half rows {half + 1}-{half + rest} replayed, faults from its sample {start}; "
      f"ARL0 {arl0:g} samples ({rest / arl0:.2f} false alarms expected per run)\n")
print("| run | raises before the fault | first raise after it (delay) | last window: direction, δ̂ ± stderr | last alarm's accumulated: direction, δ̂ ± stderr (windows, at k) | isolated (first k) | wrong isolations |")
print("|---|---|---|---|---|---|---|")
def fmt(x, s):
    return "–" if x is None else f"{x:.3f} ± {s:.3f}"
for run in sorted(os.listdir(out), key=lambda r: (r != "healthy", r)):
    path = f"{out}/{run}/run.jsonl"
    if not os.path.exists(path):
        continue
    est, alarms, truth = [], [], []
    for line in open(path):
        o = json.loads(line)
        if "truth" in o:
            truth.append(o["truth"])
        elif "alarm" in o:
            alarms.append(o["alarm"])
        else:
            est.append(o)
    faulty = [(name, d) for tr in truth for name, d in tr["deltas"].items() if d]
    fault = faulty[0][0] if faulty else None
    raises = [a["k"] for a in alarms if a["event"] == "raise"]
    before = [k for k in raises if fault is None or k < start]
    after = [k for k in raises if fault is not None and k >= start]
    last = est[-1]
    # The accumulated evidence of the last alarm (after the fault's onset in a faulty run).
    acc = next((e for e in reversed(est) if e.get("delta_accumulated") is not None
                and (fault is None or e["k"] >= start)), None)
    iso = [(e["k"], e["isolated"]) for e in est if e.get("isolated")]
    wrong = sum(1 for k, d in iso if d != fault or k < start)
    print(f"| {run} | {len(before)} {before[:4]} | "
          f"{'–' if not after else f'{after[0]} ({after[0] - start} samples)'} | "
          f"{last.get('direction')}, {fmt(last.get('delta_model'), last.get('delta_model_stderr'))} | "
          + ("–" if acc is None else f"{acc['direction_accumulated']}, "
             f"{fmt(acc['delta_accumulated'], acc['delta_accumulated_stderr'])} ({acc['evidence_windows']}, {acc['k']})")
          + f" | {'–' if not iso else f'{iso[0][1]} ({iso[0][0]})'} | {wrong} |")
EOF
echo "reports: $out/<run>/index.html" >&2
