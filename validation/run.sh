#!/usr/bin/env bash
# The validation suite: demsweep against LIGGGHTS 3.8 on the same experiment
# (validation/bench.toml), results in validation/results/, the report in docs/validation.md.
#
#   validation/run.sh            everything (LIGGGHTS 5 pours and penetrations, demsweep 6 runs,
#                                then the report): about 1 hour on 2 cores
#   validation/run.sh liggghts   only the LIGGGHTS points     (JOBS=2: two at a time)
#   validation/run.sh demsweep   only the demsweep points     (needs the LIGGGHTS seed-1 pour
#                                for the same-packing case a)
#   validation/run.sh point CASE POINT   one LIGGGHTS point (e.g. b_poured seed3)
#   validation/run.sh post       redo the LIGGGHTS points' curve.csv, meta.json and fit.json
#   validation/run.sh report     only docs/validation.md from what is in validation/results
#
# Cases: a_same_packing (LIGGGHTS' seed-1 pour penetrated by both codes), b_poured (each code's
# own pours, seeds 1-3), c_friction (mu_pp 0.2 / 0.5 / 0.8, each code's own pour of seed 1).
# LIGGGHTS comes from Debian's packages (installed here when missing); demsweep is built with
# cargo. Every point keeps its spec.toml, curve.csv (demsweep's columns, SI), fit.json (demsweep
# fit) and meta.json (zs_m, solid_fraction, grains, wall share, wall time).
set -euo pipefail
cd "$(dirname "$0")/.."
what=${1:-all}
JOBS=${JOBS:-2}
R=validation/results
DS=${DS:-target/release/demsweep}   # DS=path: another demsweep binary (then NO_BUILD=1)
export DEMSWEEP_BED_CACHE=${DEMSWEEP_BED_CACHE:-$PWD/validation/.beds}

need_liggghts() {
  if ! command -v liggghts >/dev/null 2>&1; then
    export DEBIAN_FRONTEND=noninteractive
    apt-get update -q >/dev/null && apt-get install -y -q liggghts openmpi-bin >/dev/null
  fi
}

# spec CASE POINT: writes the point's spec.toml (bench.toml with the point's change)
spec() {
  local dir=$R/$1/$2; mkdir -p "$dir"
  local extra=""
  case $2 in
    seed*) extra="bed.seed=${2#seed}";;
    mu*) extra="material.friction_pp=${2#mu}";;
  esac
  python3 - "$dir/spec.toml" "$extra" "${3:-}" <<'PY'
import sys
out, extra, packing = sys.argv[1], sys.argv[2], sys.argv[3]
text = open("validation/bench.toml").read()
sections = {"bed": [], "material": []}
if extra:
    k, v = extra.split("=")
    sec, field = k.split(".")
    sections[sec].append(f"{field} = {v}")
if packing:
    sections["bed"] += [f'packing = "{packing}"', 'packing_mode = "check"']
for sec, lines in sections.items():
    if not lines:
        continue
    if f"[{sec}]\n" in text:
        text = text.replace(f"[{sec}]\n", f"[{sec}]\n" + "\n".join(lines) + "\n", 1)
    else:
        text += f"\n[{sec}]\n" + "\n".join(lines) + "\n"
open(out, "w").write(text)
PY
  echo "$dir/spec.toml"
}

liggghts_point() { # CASE POINT
  local s; s=$(spec "$1" "$2")
  local dir=$R/$1/$2/liggghts
  rm -rf "$dir"; mkdir -p "$dir"
  "$DS" export liggghts "$s" "$dir" > "$dir/export.log"
  local t0=$(date +%s)
  if ! (cd "$dir" && LATERAL_EVERY=${LATERAL_EVERY:-64} ./run.sh) > "$dir/run.log" 2>&1; then
    echo "LIGGGHTS $1/$2 failed: $dir/run.log" >&2; return 1
  fi
  liggghts_post "$1" "$2" "$(( $(date +%s) - t0 ))"
  echo "LIGGGHTS $1/$2 done in $(( $(date +%s) - t0 )) s"
}

# liggghts_post CASE POINT [TOTAL_S]: curve.csv (with the repository's post-processing
# script), meta.json and fit.json of a finished LIGGGHTS point
liggghts_post() {
  local s=$R/$1/$2/spec.toml dir=$R/$1/$2/liggghts
  # the decks are not kept with the results: write them again for NOUT
  [ -f "$dir/run.sh" ] || "$DS" export liggghts "$s" "$dir" > /dev/null
  local zs; zs=$(sed -n 's/^zs_m=//p' "$dir/bed.txt")
  local nout; nout=$(sed -n 's/^NOUT=//p' "$dir/run.sh")
  if [ -f "$dir/lateral_contacts.dump" ]; then
    python3 src/export/liggghts/demsweep_liggghts.py curve "$dir/forces.csv" --zs "$zs" \
      --contacts "$dir/lateral_contacts.dump" --nout "$nout" > "$dir/curve.csv"
  fi
  python3 - "$dir" "${3:-0}" <<'PY'
import json, re, sys
d, total = sys.argv[1], float(sys.argv[2])
try:
    total = total or json.load(open(f"{d}/meta.json")).get("total_wall_s")
except (OSError, ValueError):
    pass
bed = dict(l.strip().split("=", 1) for l in open(f"{d}/bed.txt") if "=" in l)
dump = open(f"{d}/settled.dump").read().split("\n")
n = int(dump[dump.index("ITEM: NUMBER OF ATOMS") + 1])
loop = re.findall(r"Loop time of ([0-9.]+)", open(f"{d}/log.penetrate").read())
json.dump({"code": "liggghts", "version": "LIGGGHTS 3.8.0 (Debian)", "zs_m": float(bed["zs_m"]),
           "solid_fraction": float(bed["solid_fraction"]), "grains": n,
           "wall_weight_share": None, "fill_height_m": None,
           "wall_s": float(loop[-1]) if loop else None, "total_wall_s": total},
          open(f"{d}/meta.json", "w"), indent=1)
PY
  local phi; phi=$(python3 -c "import json;print(json.load(open('$dir/meta.json'))['solid_fraction'])")
  "$DS" fit "$dir/curve.csv" --spec "$s" --solid-fraction "$phi" > "$dir/fit.json" || true
}

demsweep_point() { # CASE POINT [PACKING]
  local s; s=$(spec "$1" "$2" "${3:-}")
  local dir=$R/$1/$2/demsweep
  rm -rf "$dir"; mkdir -p "$dir"
  local t0=$(date +%s)
  "$DS" run --spec "$s" --out "$dir" --threads "${THREADS:-1}" --quiet > "$dir/run.log" 2>&1 \
    || { echo "demsweep $1/$2 failed: $dir/run.log" >&2; return 1; }
  python3 - "$dir" "$(( $(date +%s) - t0 ))" <<'PY'
import json, sys
d, total = sys.argv[1], float(sys.argv[2])
r = json.load(open(f"{d}/run.json"))
json.dump({"code": "demsweep", "version": r["solver_version"], "zs_m": r["surface_z_m"],
           "solid_fraction": r["solid_fraction"], "grains": r["grains"],
           "wall_weight_share": r["bed"]["wall_weight_share"],
           "fill_height_m": r["bed"]["fill_height_m"], "wall_s": r["wall_s"],
           "total_wall_s": total}, open(f"{d}/meta.json", "w"), indent=1)
PY
  echo "demsweep $1/$2 done in $(( $(date +%s) - t0 )) s"
}

run_liggghts() {
  need_liggghts
  local points=("b_poured seed1" "b_poured seed2" "b_poured seed3" "c_friction mu0.2" "c_friction mu0.8")
  local running=0
  for p in "${points[@]}"; do
    liggghts_point $p &
    running=$((running + 1))
    if [ "$running" -ge "$JOBS" ]; then wait -n || true; running=$((running - 1)); fi
  done
  wait || true
  link_mu05 liggghts
}

# the mu = 0.5 point of c is seed 1 of b
link_mu05() {
  mkdir -p "$R/c_friction/mu0.5"
  rm -rf "$R/c_friction/mu0.5/$1"
  cp -r "$R/b_poured/seed1/$1" "$R/c_friction/mu0.5/$1"
  cp "$R/b_poured/seed1/spec.toml" "$R/c_friction/mu0.5/spec.toml"
}

run_demsweep() {
  local packing=$PWD/$R/b_poured/seed1/liggghts/settled.dump
  local running=0
  for p in "b_poured seed1" "b_poured seed2" "b_poured seed3" "c_friction mu0.2" "c_friction mu0.8"; do
    demsweep_point $p &
    running=$((running + 1))
    if [ "$running" -ge "$JOBS" ]; then wait -n || true; running=$((running - 1)); fi
  done
  wait || true
  link_mu05 demsweep
  if [ -f "$packing" ]; then
    demsweep_point a_same_packing seed1 "$packing"
    rm -rf "$R/a_same_packing/seed1/liggghts"
    cp -r "$R/b_poured/seed1/liggghts" "$R/a_same_packing/seed1/liggghts"
  else
    echo "no LIGGGHTS seed-1 pour yet ($packing): case a skipped" >&2
  fi
}

report() {
  mkdir -p docs/validation
  python3 validation/report.py "$R" --out docs/validation.md --figures docs/validation/ \
    --radius 0.010 --height 0.025 --density 1500 --dmean 0.00325
}

[ -n "${NO_BUILD:-}" ] || cargo build --release -q
case $what in
  liggghts) run_liggghts;;
  demsweep) run_demsweep;;
  report) report;;
  point) liggghts_point "$2" "$3";;
  demsweep-point) demsweep_point "$2" "$3" "${4:-}";;
  same-packing)
    demsweep_point a_same_packing seed1 "$PWD/$R/b_poured/seed1/liggghts/settled.dump"
    rm -rf "$R/a_same_packing/seed1/liggghts"
    cp -r "$R/b_poured/seed1/liggghts" "$R/a_same_packing/seed1/liggghts";;
  post) for d in "$R"/*/*/liggghts; do p=${d%/liggghts}; liggghts_post "$(basename "$(dirname "$p")")" "$(basename "$p")"; done;;
  all) run_liggghts; run_demsweep; report;;
  *) echo "usage: $0 [all|liggghts|demsweep|report]" >&2; exit 2;;
esac
