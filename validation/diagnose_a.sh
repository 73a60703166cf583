#!/usr/bin/env bash
# Case (a) diagnostics: where does demsweep's +9-12% total vertical force on LIGGGHTS' own
# packing come from? Two LIGGGHTS variants of the same penetration, results next to case a:
#   liggghts_one_mesh          one closed STL (bottom + lateral + top) instead of three
#                              meshes, so a grain on the bottom rim has one contact, not two;
#                              restarted from the seed-1 pour (springs loaded), as case a
#   liggghts_unloaded_springs  LIGGGHTS starting from demsweep's relaxed copy of the same
#                              dump (read_data: every tangential spring unloaded, as demsweep
#                              starts), relaxed under LIGGGHTS' laws, then penetrated
# Needs the seed-1 LIGGGHTS pour (validation/run.sh point b_poured seed1). About 15 core-min
# each on an idle machine. Compare F_total,z (fbot_z + flat_z + ftop_z in forces.csv; one
# mesh: fbot_z alone) with case a's two codes.
set -euo pipefail
cd "$(dirname "$0")/.."
DS=${DS:-target/release/demsweep}
[ -n "${NO_BUILD:-}" ] || cargo build --release -q
export DEMSWEEP_BED_CACHE=${DEMSWEEP_BED_CACHE:-$PWD/validation/.beds}
A=validation/results/a_same_packing/seed1
B=validation/results/b_poured/seed1/liggghts
[ -f $B/settled.restart ] || { echo "no seed-1 LIGGGHTS pour in $B" >&2; exit 1; }
[ -f $A/spec.toml ] || { echo "run case a first (validation/run.sh same-packing)" >&2; exit 1; }

one=$A/liggghts_one_mesh
rm -rf "$one"; mkdir -p "$one"
"$DS" export liggghts $A/spec.toml "$one" > /dev/null
cp $B/settled.restart $B/settled.dump "$one"/
python3 - "$one" <<'PY'
import sys
d = sys.argv[1]
body = ""
for f in ["bottom.stl", "lateral.stl", "top.stl"]:
    t = open(f"{d}/{f}").read()
    body += t[t.index("\n") + 1:t.rindex("endsolid")]
open(f"{d}/all.stl", "w").write("solid intruder\n" + body + "endsolid intruder\n")
s = open(f"{d}/in.penetrate").read()
s = s.replace("fix bot all mesh/surface/stress file bottom.stl", "fix bot all mesh/surface/stress file all.stl")
s = s.replace("mesh n_meshes 3 meshes bot lat top", "mesh n_meshes 1 meshes bot")
open(f"{d}/in.penetrate", "w").write(s)
PY
(cd "$one" && SKIP_SETTLE=1 LATERAL_EVERY=0 ./run.sh > run.log 2>&1)
echo "one mesh done: $one/forces.csv"

springs=$A/liggghts_unloaded_springs
rm -rf "$springs"; mkdir -p "$springs"
"$DS" export liggghts $A/spec.toml "$springs" --with-bed > "$springs/export.log"
(cd "$springs" && LATERAL_EVERY=0 ./run.sh > run.log 2>&1)
echo "unloaded springs done: $springs/forces.csv"
