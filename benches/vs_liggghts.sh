#!/usr/bin/env bash
# demsweep bench against LIGGGHTS 3.8 on the same bed, alternating the two (A B A B …) and
# quoting medians.
# usage: benches/vs_liggghts.sh [threads=1] [rounds=3] [steps=20000]
# DEMSWEEP_ARGS adds options to `demsweep bench` (e.g. "--skin 0.001", LIGGGHTS' skin).
# Needs the release binary (cargo build --release) and LIGGGHTS_BENCH: the LIGGGHTS bench
# script of the standard bench bed (jobs/bench.toml's 80 x 80 mm box), called as
# `LIGGGHTS_BENCH STEPS RANKS` and printing `liggghts_particle_steps_per_s=...`.
set -euo pipefail
threads=${1:-1}; rounds=${2:-3}; steps=${3:-20000}
root=$(cd "$(dirname "$0")/.." && pwd)
demsweep=${DEMSWEEP:-$root/target/release/demsweep}
peer=${LIGGGHTS_BENCH:?set LIGGGHTS_BENCH to the LIGGGHTS bench script of the standard bed (see the header)}
median() { sort -n | awk '{a[NR]=$1} END {print (NR % 2) ? a[(NR+1)/2] : (a[NR/2] + a[NR/2+1]) / 2}'; }
ours=(); theirs=()
for r in $(seq "$rounds"); do
  # shellcheck disable=SC2086
  a=$("$demsweep" bench --threads "$threads" --steps "$steps" ${DEMSWEEP_ARGS:-} | sed -n 's/^particle_steps_per_s=//p')
  b=$(bash "$peer" "$steps" "$threads" | sed -n 's/^liggghts_particle_steps_per_s=//p')
  echo "round $r: demsweep $a  liggghts $b  (load $(cut -d' ' -f1 /proc/loadavg))"
  ours+=("$a"); theirs+=("$b")
done
ma=$(printf '%s\n' "${ours[@]}" | median); mb=$(printf '%s\n' "${theirs[@]}" | median)
awk -v a="$ma" -v b="$mb" -v t="$threads" 'BEGIN {
  printf "threads=%s demsweep_median=%.0f liggghts_median=%.0f ratio=%.2f\n", t, a, b, a / b }'
