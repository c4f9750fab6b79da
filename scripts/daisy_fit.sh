#!/usr/bin/env bash
# Held-out simulation fit (VAF) of markov-fdi identify on DaISy files.
# The data are research-use files read from ../shared/data/daisy (not in this repository).
# Each file: channel means removed, the first 70 % identifies, the last 30 % validates
# (initial state fitted by least squares). Two rows per file: a fixed order given in
# advance, and `--order auto`, which picks the order by the fit on the same held-out part
# (so its VAF is optimistic).
# Run from the repository root: bash scripts/daisy_fit.sh
set -euo pipefail
cd "$(dirname "$0")/.."
DAISY=${DAISY:-../shared/data/daisy}
[ -d "$DAISY" ] || { echo "no DaISy data at $DAISY" >&2; exit 1; }
cargo build --release -q
BIN=target/release/markov-fdi
echo "| file | m | l | i | order | n | VAF % (held-out, per output) |"
echo "|---|---|---|---|---|---|---|"
while read -r file m l i n extra; do
  for order in "$n" auto; do
    # shellcheck disable=SC2086
    line=$($BIN identify --data "$DAISY/$file" --inputs "$m" --outputs "$l" --block-rows "$i" \
      --order "$order" --remove-mean --holdout 0.3 $extra 2>&1) || { echo "| $file | $m | $l | $i | $order | error: ${line##*error: } | |"; continue; }
    echo "$line" | python3 -c "
import json, sys
d = json.load(sys.stdin)
v = ', '.join(f'{x:.1f}' for x in d['validation']['vaf_percent'])
print(f\"| $file | $m | $l | $i | $order | {d['n']} | {v} |\")"
  done
done <<'LIST'
dryer.dat 1 1 10 4
CD_player_arm.dat 2 2 10 4
robot_arm.dat 1 1 10 6
ballbeam.dat 1 1 10 2
exchanger.dat 1 1 10 3 --columns 1,2
heating_system.dat 1 1 10 2 --columns 1,2
thermic_res_wall.dat 2 1 10 3
winding.dat 5 2 5 4
glassfurnace.dat 3 6 5 6 --columns 1-9
LIST
