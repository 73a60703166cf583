#!/bin/bash
# demsweep -> LIGGGHTS 3.8.0: the whole experiment (written from run.sh.tmpl)
#   1. settle: in.settle_packing if packing.data exists, else in.settle (the pour)
#   2. free surface zs (demsweep's rule), start zb0 = zs + d_max, nrun = ceil((L + d_max)/(v dt))
#   3. in.penetrate
#   4. curve.csv (demsweep's columns) and bed.txt (zs, solid fraction)
# environment: RANKS (MPI ranks, default 1), LIGGGHTS (binary, default liggghts),
#              MPIRUN (default mpirun), LATERAL_EVERY (steps between per-contact dumps for the
#              lateral normal/tangential split, default 8 = every sample; 0 = off, columns nan),
#              SKIP_SETTLE=1 (reuse settled.restart / settled.dump)
set -euo pipefail
cd "$(dirname "$0")"

RANKS=${RANKS:-1}
LIGGGHTS=${LIGGGHTS:-liggghts}
MPIRUN=${MPIRUN:-mpirun}
LATERAL_EVERY=${LATERAL_EVERY:-8}
PY=${PYTHON:-python3}

DT=0.000007586401978078439
V=0.02
DMAX=0.004
HEIGHT=0.025
RADIUS=0.01
NOUT=1648

run_lig() { # deck log [extra -var pairs...]
    local deck=$1 log=$2; shift 2
    local cmd=("$LIGGGHTS" -in "$deck" -log "$log" -var px "$RANKS" "$@")
    if [ "$RANKS" -gt 1 ]; then
        local flags=()
        [ "$(id -u)" = 0 ] && flags+=(--allow-run-as-root)
        cmd=("$MPIRUN" "${flags[@]}" -np "$RANKS" "${cmd[@]}")
    fi
    local t0=$(date +%s.%N)
    if ! "${cmd[@]}" > "${log}.screen" 2>&1; then
        echo "run.sh: $deck failed, see $log and ${log}.screen" >&2
        grep -h "ERROR" "$log" "${log}.screen" >&2 || true
        exit 1
    fi
    local t1=$(date +%s.%N)
    echo "run.sh: $deck done in $("$PY" -c "print(round($t1-$t0,1))") s"
}

# 1. settle
if [ "${SKIP_SETTLE:-0}" != 1 ]; then
    rm -f settled.restart settled.dump
    if [ -f packing.data ]; then
        run_lig in.settle_packing log.settle
    else
        run_lig in.settle log.settle
    fi
    grep -q "^SETTLE_DONE" log.settle || { echo "run.sh: settle did not finish" >&2; exit 1; }
    grep "^SETTLE_DONE" log.settle
    grep -q "at_rest 1" log.settle || echo "run.sh: WARNING: the bed did not come to rest (KE/PE >= 1e-6)" >&2
fi
[ -f settled.restart ] && [ -f settled.dump ] || { echo "run.sh: no settled.restart / settled.dump" >&2; exit 1; }

# 2. surface, start, steps
ZS=$("$PY" demsweep_liggghts.py surface settled.dump --radius "$RADIUS" --column "$DMAX")
read ZB0 NRUN <<< "$("$PY" -c "
import math
zs, v, dt, dmax, L = $ZS, $V, $DT, $DMAX, $HEIGHT
print(repr(zs + dmax), math.ceil((L + dmax) / (v * dt) - 1e-9))")"
PHI=$("$PY" demsweep_liggghts.py phi settled.dump --width 0.08 --length 0.08 --dmax "$DMAX" --zs "$ZS")
printf 'zs_m=%s\nzb0_m=%s\nnrun=%s\nsolid_fraction=%s\n' "$ZS" "$ZB0" "$NRUN" "$PHI" | tee bed.txt

# 3. penetration
for f in bottom.stl lateral.stl top.stl; do
    [ -f "$f" ] || { echo "run.sh: missing $f" >&2; exit 1; }
done
rm -f forces.csv lateral_contacts.dump
run_lig in.penetrate log.penetrate -var zs "$ZS" -var zb0 "$ZB0" -var nrun "$NRUN" -var latev "$LATERAL_EVERY"
grep -q "^PENETRATION_DONE" log.penetrate || { echo "run.sh: penetration did not finish" >&2; exit 1; }
grep "^PENETRATION_DONE" log.penetrate
grep "Loop time" log.penetrate | tail -1

# 4. curve
if [ "$LATERAL_EVERY" -gt 0 ] && [ -f lateral_contacts.dump ]; then
    "$PY" demsweep_liggghts.py curve forces.csv --zs "$ZS" --contacts lateral_contacts.dump --nout "$NOUT" > curve.csv
else
    "$PY" demsweep_liggghts.py curve forces.csv --zs "$ZS" > curve.csv
fi
echo "run.sh: wrote curve.csv ($(($(wc -l < curve.csv) - 1)) samples), bed.txt"
