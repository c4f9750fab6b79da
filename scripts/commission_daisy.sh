#!/usr/bin/env bash
# Commission the multi-channel DaISy records on their first half (README, Monitoring your
# own plant): per record the order, the window and how it was chosen, and per kept
# direction the gain change one window resolves and the one it needs to tell it from its
# nearest other direction (`isolation`), from `markov-fdi commission`'s JSON. A 10 %
# sensor gain is isolated in one window only where its "told apart" figure is below 0.1.
# Reads ../shared/data/daisy in place (research-use data, not copied). Release build;
# about four minutes when built (evaporator and glassfurnace take most).
#   bash scripts/commission_daisy.sh [DAISY_DIR]
set -euo pipefail
cd "$(dirname "$0")/.."
daisy=${1:-../shared/data/daisy}
cargo build --quiet --release --bin markov-fdi
bin=target/release/markov-fdi
out=target/commission-daisy
mkdir -p "$out"
# name file inputs outputs columns rows(first half)
records="
cstr cstr.dat 1 2 1,2,3 3750
thermic_res_wall thermic_res_wall.dat 2 1 0,1,2 840
CD_player_arm CD_player_arm.dat 2 2 0,1,2,3 1024
glassfurnace glassfurnace.dat 3 6 1,2,3,4,5,6,7,8,9 623
evaporator evaporator.dat 3 3 0,1,2,3,4,5 3152
winding winding.dat 5 2 0,1,2,3,4,5,6 1250
dryer2 dryer2.dat 3 3 1,2,3,4,5,6 433
"
printf '| record | m x l | rows | n | j | T | choice | direction: resolves / told from (at) |\n'
printf '|---|---|---|---|---|---|---|---|\n'
while read -r name file m l cols rows; do
    [ -n "$name" ] || continue
    if ! json=$("$bin" commission --data "$daisy/$file" --inputs "$m" --outputs "$l" \
        --columns "$cols" --rows "$rows" --out "$out/$name.toml" 2>"$out/$name.err"); then
        printf '| %s | %sx%s | 1-%s | | | | refused | %s |\n' "$name" "$m" "$l" "$rows" \
            "$(tail -1 "$out/$name.err" | sed 's/.*: \(not monitorable\|too short\|no clear order\|unstable fit\|not exciting\)/\1/' | cut -c1-150)"
        continue
    fi
    python3 - "$name" "$m" "$l" "$rows" "$json" <<'EOF'
import json, sys
name, m, l, rows, text = sys.argv[1:]
c = json.loads(text)
w = next(w for w in c["windows"] if w["columns"] == c["columns"])
fig = dict(zip(c["directions"], w["resolvable"]))
def num(x):
    return "never" if x is None else f"{x:.3f}"
cells = []
for i in c["isolation"]:
    told = "" if i["told_from"] is None else f" / {i['told_from']} ({num(i['at'])})"
    cells.append(f"{i['name']} {fig[i['name']]:.3f}{told}")
for d in c["dropped_faults"]:
    cells.append(f"{d['name']} left out ({d['resolvable_delta']:.3f})")
print(f"| {name} | {m}x{l} | 1-{rows} | {c['n']} | {c['columns']} | {c['window_samples']} | "
      f"{c['window_choice']} | {'; '.join(cells)} |")
EOF
done <<< "$records"
