#!/usr/bin/env bash
# The grain-scale study (docs/grain-scale.md): jobs/grain-scale.toml, the precision study's
# bed with grains 1.5 times larger (R/d_mean 2.05 against 3.08), at mu 0.2 and 0.6, seeds
# 1-20. A server on an SQLite file in studies/grain-scale/, two one-thread workers.
#
#   studies/grain_scale.sh run       run the job; stops with Ctrl-C or kill, and a later
#                                    `run` goes on where it stopped
#   studies/grain_scale.sh report    a report server loaded from results.sql (no worker):
#                                    writes docs/grain-scale/: status, the K(mu) table, and
#                                    the same table of the precision study's runs at the
#                                    same mu (its 12 seeds, from its results.sql),
#                                    and compare.md (studies/grain_scale_compare.py)
#   studies/grain_scale.sh snapshot  write the finished results to studies/grain-scale/results.sql
#
# Server, results.sql, workers: studies/lib.sh. DS=/path/to/demsweep uses another binary.
cd "$(dirname "$0")/.."
DIR=studies/grain-scale
PORT=${PORT:-18443}
source studies/lib.sh
OUT=docs/grain-scale

# The status of sweep $1 into $OUT/$2, and its K(mu) table into $OUT/kmu-$3.md and .csv.
tables() {
  "$DS" status "$1" > "$OUT/$2" || true
  "$DS" table k-mu --sweep "$1" --format md > "$OUT/kmu-$3.md"
  "$DS" table k-mu --sweep "$1" --format csv > "$OUT/kmu-$3.csv"
}

case "${1:-run}" in
  run)
    start_server
    submit jobs/grain-scale.toml grain-scale ""
    work grain-scale
    ;;
  snapshot)
    snapshot
    ;;
  report)
    mkdir -p "$OUT"
    narrow jobs/precision-fixed12.toml grain-scale-reference "" \
      | sed 's/^"material.friction_pp" = \[.*\]/"material.friction_pp" = [0.2, 0.6]/' \
      > "$DIR/report-reference.toml"
    # the reference: the precision study's runs at the same mu (seeds 1-12), on a report
    # server of its own loaded from that study's results.sql (two studies' results.sql
    # number their rows alike, so they do not share a database)
    (
      DIR=studies/precision RESULTS=studies/precision/results.sql PORT=$((PORT + 10))
      start_report_server
      reference=$("$DS" submit "studies/grain-scale/report-reference.toml" | tail -1)
      tables "$reference" status-reference.txt reference
    )
    start_report_server
    coarse=$("$DS" submit jobs/grain-scale.toml | tail -1)
    tables "$coarse" status.txt coarse
    python3 studies/grain_scale_compare.py "$OUT/kmu-coarse.csv" "$OUT/kmu-reference.csv" > "$OUT/compare.md"
    echo "$OUT/: $(ls "$OUT" | tr '\n' ' ')"
    ;;
  *) echo "usage: $0 run|report|snapshot" >&2; exit 2;;
esac
