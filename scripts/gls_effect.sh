#!/usr/bin/env bash
# The generalised least-squares fit against the plain one on real records: per DaISy
# record, commission the first half (as scripts/commission_daisy.sh), train on it with
# --calibration-data the same rows (the fit's reference from the record's own windows),
# then `examples/gls_effect`: simulated faulty windows at |delta| = SIZE (coverage of
# 2 stderr, smallest residual right, decided at 1 % wrong) and the record's held-out
# second half (median delta and delta/stderr of every direction on healthy data), plain
# and weighted side by side. Reads ../shared/data/daisy in place; outputs in
# target/gls-effect/. Release build; about 10 minutes on 2 cores.
#   bash scripts/gls_effect.sh [DAISY_DIR] [RECORDS...]
set -euo pipefail
cd "$(dirname "$0")/.."
daisy=${1:-../shared/data/daisy}
shift || true
want=" ${*:-cstr evaporator glassfurnace} "
cargo build --quiet --release --bin markov-fdi --example gls_effect
bin=target/release/markov-fdi
out=target/gls-effect
mkdir -p "$out"
# name file inputs outputs columns rows(first half)
records="
cstr cstr.dat 1 2 1,2,3 3750
evaporator evaporator.dat 3 3 0,1,2,3,4,5 3152
glassfurnace glassfurnace.dat 3 6 1,2,3,4,5,6,7,8,9 623
"
while read -r name file m l cols rows; do
    [ -n "$name" ] || continue
    case "$want" in *" $name "*) ;; *) continue ;; esac
    "$bin" commission --data "$daisy/$file" --inputs "$m" --outputs "$l" --columns "$cols" \
        --rows "$rows" --out "$out/$name.toml" >"$out/$name.commission.json" 2>"$out/$name.commission.err"
    "$bin" train --quiet --config "$out/$name.toml" --out "$out/$name.model.json" \
        --calibration-data "$daisy/$file" --columns "$cols" --rows "$rows" \
        >"$out/$name.train.json" 2>"$out/$name.train.err"
    total=$(grep -cv '^\s*$' "$daisy/$file" || true)
    echo "## $name"
    target/release/examples/gls_effect "$out/$name.toml" "$out/$name.model.json" \
        "$daisy/$file" "$cols" "$rows" "$((total - rows))" | tee "$out/$name.effect.md"
done <<< "$records"
