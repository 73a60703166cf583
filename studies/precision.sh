#!/usr/bin/env bash
# The precision study (README "Replicates to a target error bar"): the friction sweep of
# jobs/precision.toml, k within ±5% at 95% with 3–12 seeds a point, against a fixed 3 and a
# fixed 12 seeds on the same runs. A server on an SQLite file in studies/precision/, two
# one-thread workers.
#
#   studies/precision.sh run       run jobs/precision-fixed12.toml (48 runs, seeds 1–12 at four
#                                  friction values); stops with Ctrl-C or kill, and a later
#                                  `run` goes on where it stopped
#   studies/precision.sh report    submit jobs/precision.toml to a report server loaded from
#                                  results.sql: the adaptive sweep is answered from the result
#                                  cache run for run (its seeds are fixed12's), and its
#                                  decisions (which point gets another seed) are the server's
#                                  own. Writes docs/precision/: the adaptive sweep's status,
#                                  its K(mu) table and report, the same sweep with its target
#                                  on K, the fixed-3 and fixed-12 tables, and
#                                  compare.md: runs and intervals side by side, with both
#                                  adaptive sweeps also with step = "planned"
#   studies/precision.sh snapshot  write the finished results to studies/precision/results.sql
#
# The fixed-3 comparison is the fixed-12 grid narrowed to seeds 1–3 (the adaptive sweep's
# first round).
# Server, results.sql, workers: studies/lib.sh. DS=/path/to/demsweep uses another binary.
cd "$(dirname "$0")/.."
DIR=studies/precision
PORT=${PORT:-18433}
source studies/lib.sh
OUT=docs/precision

case "${1:-run}" in
  run)
    start_server
    submit jobs/precision-fixed12.toml precision-fixed12 ""
    work precision
    ;;
  snapshot)
    snapshot
    ;;
  report)
    start_report_server
    mkdir -p "$OUT"
    fixed=$("$DS" submit jobs/precision-fixed12.toml | tail -1)
    # a fixed 3 seeds: the fixed-12 grid narrowed to seeds 1-3 (the adaptive sweep's first
    # round), and the adaptive sweep with the target on K = lg k instead of k
    narrow jobs/precision-fixed12.toml precision-fixed3 "1, 2, 3" > "$DIR/report-fixed3.toml"
    narrow jobs/precision.toml precision-K "" | sed 's/^target = "k"/target = "K"/' > "$DIR/report-K.toml"
    # both again with step = "planned" (the seeds the scatter asks for at once)
    for t in k K; do
      narrow jobs/precision.toml "precision-$t-planned" "" | sed "s/^target = \"k\"/target = \"$t\"/" \
        | sed 's/^max = 12$/max = 12\nstep = "planned"/' > "$DIR/report-$t-planned.toml"
    done
    fixed3=$("$DS" submit "$DIR/report-fixed3.toml" | tail -1)
    adaptive=$("$DS" submit jobs/precision.toml | tail -1)
    adaptive_k=$("$DS" submit "$DIR/report-K.toml" | tail -1)
    planned=$("$DS" submit "$DIR/report-k-planned.toml" | tail -1)
    planned_k=$("$DS" submit "$DIR/report-K-planned.toml" | tail -1)
    # the adaptive sweeps' decisions run as each cached answer lands: wait until each is
    # done (every point met or at max) or its open runs are ones the cache cannot answer
    for sweep in "$adaptive" "$adaptive_k" "$planned" "$planned_k"; do
      for _ in $(seq 60); do
        state=$(curl -sf -H "Authorization: Bearer $DEMSWEEP_TOKEN" "$DEMSWEEP_SERVER/api/v1/sweeps/$sweep" \
          | python3 -c "import json,sys; print(json.load(sys.stdin)['state'])")
        [ "$state" = done ] && break
        sleep 1
      done
    done
    "$DS" status "$adaptive" > "$OUT/status-adaptive.txt" || true
    "$DS" status "$adaptive_k" > "$OUT/status-adaptive-K.txt" || true
    "$DS" status "$fixed" > "$OUT/status-fixed12.txt" || true
    "$DS" table k-mu --sweep "$adaptive" --format md > "$OUT/kmu-adaptive.md"
    "$DS" table k-mu --sweep "$adaptive_k" --format md > "$OUT/kmu-adaptive-K.md"
    "$DS" table k-mu --sweep "$fixed3" --format md > "$OUT/kmu-fixed3.md"
    "$DS" table k-mu --sweep "$fixed" --format md > "$OUT/kmu-fixed12.md"
    "$DS" table k-mu --sweep "$fixed" --format md --estimator two-segment > "$OUT/kmu-fixed12-two-segment.md"
    "$DS" report --sweep "$adaptive" --out "$OUT/report-adaptive"
    python3 studies/precision_compare.py "$DEMSWEEP_SERVER" "$DEMSWEEP_TOKEN" fixed3="$fixed3" \
      adaptive="$adaptive" adaptive-K="$adaptive_k" planned="$planned" planned-K="$planned_k" \
      fixed12="$fixed" > "$OUT/compare.md"
    echo "$OUT/: $(ls "$OUT" | tr '\n' ' ')"
    ;;
  *) echo "usage: $0 run|report|snapshot" >&2; exit 2;;
esac
