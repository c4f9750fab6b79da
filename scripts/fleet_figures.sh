#!/usr/bin/env bash
# A fleet of diagnosers on one machine: a router, N `diagnose` processes sharing one
# prefix, one `plant --count P` process publishing one-sample JSON messages, all clients
# of the router on 127.0.0.1. Per run: samples published and processed (every plant's by
# exactly one member), the members' CPU over the load (from /proc, so start-up and idle
# are left out), per processed sample, and what each member received for plants it does
# not serve.
#
#   scripts/fleet_figures.sh [--plants P] [--rate-hz R] [--seconds S] [RUN...]
#   RUN = MEMBERSxWORKERS, default: 1x2 1x1 2x1 3x1
#   e.g. scripts/fleet_figures.sh --plants 30 --rate-hz 500 --seconds 10
#
# Prints one markdown row per run.
set -euo pipefail
cd "$(dirname "$0")/.."
plants=30
rate=500
seconds=10
runs=()
while [[ $# -gt 0 ]]; do
  case "$1" in
    --plants) plants=$2; shift 2 ;;
    --rate-hz) rate=$2; shift 2 ;;
    --seconds) seconds=$2; shift 2 ;;
    *) runs+=("$1"); shift ;;
  esac
done
[[ ${#runs[@]} -gt 0 ]] || runs=(1x2 1x1 2x1 3x1)
source scripts/lib.sh
ensure_release_bin
config=config/paper.toml
model=$(model_for "$config")
out=target/fleet-figures
mkdir -p "$out"
hz=$(getconf CLK_TCK)
cpu_of() { awk -v hz="$hz" '{ sub(/^.*\) /, ""); print ($12 + $13) / hz }' "/proc/$1/stat"; }
samples=$((rate * seconds))

echo "| members × workers | offered/s | published | processed | lost | CPU µs/sample, all members | per member: plants, processed, not owned, CPU s |"
echo "|---|---|---|---|---|---|---|"
for run in "${runs[@]}"; do
  members=${run%x*}
  workers=${run#*x}
  port=$(free_port)
  ep=tcp/127.0.0.1:$port
  $bin router --listen "$ep" 2> "$out/router.log" &
  router=$!
  pids=()
  for i in $(seq "$members"); do
    RUST_LOG=info,zenoh=warn $bin diagnose --config "$config" --model "$model" --zenoh-config config/zenoh-client.json5 \
      --connect "$ep" --id "d$i" --workers "$workers" 2> "$out/d$i.log" &
    pids+=($!)
  done
  # Every member up: each logs "diagnoser running" once it has joined the fleet and
  # subscribed; the last one's token then reaches the others within milliseconds.
  for i in $(seq "$members"); do
    for _ in $(seq 400); do
      grep -q "diagnoser running" "$out/d$i.log" 2>/dev/null && break
      sleep 0.05
    done
    grep -q "diagnoser running" "$out/d$i.log" || { cat "$out/d$i.log" >&2; exit 1; }
  done
  sleep 0.3
  declare -A before
  for p in "${pids[@]}"; do before[$p]=$(cpu_of "$p"); done
  $bin plant --config "$config" --name f --count "$plants" --rate-hz "$rate" --samples "$samples" \
    --zenoh-config config/zenoh-client.json5 --connect "$ep" 2> "$out/plant.log"
  sleep 1  # the queues drain (bounded by the latency budget, 100 ms)
  : > "$out/cpu"
  for p in "${pids[@]}"; do
    python3 -c "print($(cpu_of "$p") - ${before[$p]})" >> "$out/cpu"
  done
  for p in "${pids[@]}"; do kill -TERM "$p"; done
  for p in "${pids[@]}"; do wait "$p" || true; done
  kill -TERM $router; wait $router || true
  python3 - "$members" "$workers" "$plants" "$rate" "$samples" "$out" <<'EOF'
import json, sys
members, workers, plants, rate, samples, out = sys.argv[1:]
members, plants, rate, samples = int(members), int(plants), float(rate), int(samples)
cpus = [float(x) for x in open(f"{out}/cpu").read().split()]
cpu = sum(cpus)
published = plants * samples
processed, per = 0, []
for i in range(1, members + 1):
    s = json.loads(open(f"{out}/d{i}.log").read().strip().splitlines()[-1])
    p = s.get("plants") or {}
    n = sum(c.get("processed", 0) for c in p.values())
    processed += n
    per.append(f"d{i}: {len(p)}, {n}, {s['fleet']['not_owned']}, {cpus[i - 1]:.2f}")
lost = published - processed
print(f"| {members} × {workers} | {plants * rate:.0f} | {published} | {processed} | {lost} | "
      f"{cpu * 1e6 / max(processed, 1):.1f} | {'; '.join(per)} |")
EOF
done
