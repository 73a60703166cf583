#!/usr/bin/env bash
# The convergence study (docs/convergence.md): how K depends on the penetration rate
# (jobs/convergence-rate.toml and jobs/convergence-rate-slow.toml: v = 0.01 and 0.005 m/s beside the precision study's 0.02, at
# μ_pp 0.6 and 0.2, seeds 1-6). A server on an SQLite file in studies/convergence/, two
# one-thread workers.
#
#   studies/convergence.sh run       run the ladder; stops with Ctrl-C or kill, and a later
#                                    `run` goes on where it stopped
#   studies/convergence.sh snapshot  write the finished results to studies/convergence/results.sql
#
# Server, results.sql, workers: studies/lib.sh. DS=/path/to/demsweep uses another binary.
cd "$(dirname "$0")/.."
DIR=studies/convergence
PORT=${PORT:-18453}
source studies/lib.sh

case "${1:-run}" in
  run)
    start_server
    submit jobs/convergence-rate.toml convergence-rate ""
    submit jobs/convergence-rate-slow.toml convergence-rate-slow ""
    work convergence
    ;;
  snapshot)
    snapshot
    ;;
  *) echo "usage: $0 run|snapshot" >&2; exit 2;;
esac
