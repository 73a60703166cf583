#!/usr/bin/env bash
# The confinement study (docs/confinement.md) through the service: a server on an SQLite file
# in studies/confinement/, two one-thread workers, jobs/confinement.toml submitted seed by
# seed (both laterals of a seed first, the W = 240 mm runs of that seed last), then the field
# tables and the figure of k against W/R~ written into docs/confinement/.
#
#   studies/confinement.sh run      start (or resume) the study; stops with Ctrl-C or kill,
#                                   and a later `run` goes on where it stopped
#   studies/confinement.sh report   tables and figure from what has finished
#   studies/confinement.sh floor    the floor-distance job (jobs/confinement-floor.toml)
#   studies/confinement.sh tables   docs/confinement/k_width.*: the field table of every
#                                   finished run, fitted by today's estimators (run folders
#                                   from results.sql, studies/to_dirs.py; any solver version)
#   studies/confinement.sh snapshot write the finished results to studies/confinement/results.sql
#
# Server, results.sql, workers: studies/lib.sh. DS=/path/to/demsweep uses another binary.
cd "$(dirname "$0")/.."
DIR=studies/confinement
PORT=${PORT:-18431}
source studies/lib.sh
mkdir -p docs/confinement

case "${1:-run}" in
  tables)
    dirs=$(mktemp -d)
    python3 studies/to_dirs.py "$DIR" "$dirs"
    now=target/release/demsweep
    for f in md csv json; do
      "$now" table field bed.width+bed.length "$dirs"/*/ --format $f > docs/confinement/k_width.$f
    done
    "$now" table field bed.width+bed.length "$dirs"/*/ --format md \
      --plot docs/confinement/k_width.svg --x-scale 100 --x-label "box side W/R̃ (R̃ = 10 mm)" > /dev/null
    rm -rf "$dirs"
    ;;
  run)
    start_server
    for seed in 1 2 3; do
      submit jobs/confinement.toml "confinement-seed$seed" "$seed" "0.06, 0.08, 0.10, 0.12, 0.16"
      submit jobs/confinement.toml "confinement-seed$seed-w240" "$seed" "0.24"
    done
    work study
    ;;
  floor)
    start_server
    submit jobs/confinement-floor.toml confinement-floor "1, 2, 3"
    work floor
    ;;
  snapshot)
    snapshot
    ;;
  report)
    start_report_server
    # every finished run of the whole job: the job submitted whole is answered from the
    # result cache, its other runs stay queued (no worker serves this server)
    id=$("$DS" submit jobs/confinement.toml | tail -1)
    "$DS" status "$id" || true
    for f in md csv; do
      "$DS" table field bed.width+bed.length --sweep "$id" --format $f > docs/confinement/k_width.$f
    done
    "$DS" table field bed.width+bed.length --sweep "$id" --format json > docs/confinement/k_width.json
    "$DS" table field bed.width+bed.length --sweep "$id" --format md \
      --plot docs/confinement/k_width.svg --x-scale 100 --x-label "box side W/R̃ (R̃ = 10 mm)" > /dev/null
    fid=$("$DS" submit jobs/confinement-floor.toml | tail -1)
    "$DS" table field bed.height --sweep "$fid" --format md > docs/confinement/k_height.md
    "$DS" table field bed.height --sweep "$fid" --format md \
      --plot docs/confinement/k_height.svg --x-scale 1000 --x-label "fill height H, mm" > /dev/null 2>&1 \
      || rm -f docs/confinement/k_height.md docs/confinement/k_height.svg  # no floor run finished yet
    python3 studies/confinement_window.py "$RESULTS" > /dev/null
    echo "docs/confinement/: $(ls docs/confinement | tr '\n' ' ')"
    ;;
  *) echo "usage: $0 run|floor|report|snapshot" >&2; exit 2;;
esac
