#!/bin/bash
# demsweep workers as a Slurm job array, against a server on a login or service node.
#
#   # on the service node (listening beyond loopback, reachable from the compute nodes):
#   demsweep serve --db $HOME/demsweep/demsweep.db --listen 0.0.0.0:8080
#   demsweep token create --db $HOME/demsweep/demsweep.db --role work     # once; save it
#   # the server, the token and the binary for the workers, in a file the nodes can read
#   # (so that it works where sbatch exports nothing, SBATCH_EXPORT=NONE):
#   mkdir -p ~/.config/demsweep
#   cat > ~/.config/demsweep/worker.env <<EOF
#   DEMSWEEP_SERVER=http://login1:8080
#   DEMSWEEP_TOKEN=ds_...
#   DEMSWEEP_BIN=$HOME/.cargo/bin/demsweep
#   EOF
#   chmod 600 ~/.config/demsweep/worker.env
#   # from the repository's root:
#   sbatch --array=0-31 deploy/slurm/workers.sbatch
#
# Variables (from worker.env, or exported before sbatch where sbatch exports them):
#   DEMSWEEP_SERVER, DEMSWEEP_TOKEN  the server and a work token (required)
#   DEMSWEEP_BIN        the demsweep binary on a file system the compute nodes see (default:
#                       demsweep on the node's PATH)
#   DEMSWEEP_ENV        the variables file (default ~/.config/demsweep/worker.env)
#   DEMSWEEP_IDLE_EXIT  seconds with nothing to claim before a worker exits (default 600)
#   DEMSWEEP_REQUEUE    1 (default): a task stopped by its time limit requeues itself; 0: not
#
# Every array task is one worker using all CPUs of its task. A worker exits by itself after
# DEMSWEEP_IDLE_EXIT seconds with nothing to claim, so the array frees the nodes once the
# queue is empty. Near the time limit Slurm sends SIGTERM to this script (--signal below):
# the worker checkpoints, uploads the checkpoint and gives its lease back, and the task
# requeues itself (scontrol requeue), so the given-back runs do not wait for someone to
# submit more workers. Logs: demsweep-worker-<job>_<task>.out in the folder sbatch ran in.
#
#SBATCH --job-name=demsweep-worker
#SBATCH --array=0-7
#SBATCH --ntasks=1
#SBATCH --cpus-per-task=8
#SBATCH --mem-per-cpu=1G
#SBATCH --time=24:00:00
#SBATCH --signal=B:TERM@300
#SBATCH --requeue
#SBATCH --output=demsweep-worker-%A_%a.out

set -euo pipefail

home=${HOME:-$(getent passwd "$(id -un)" | cut -d: -f6)}
env_file=${DEMSWEEP_ENV:-$home/.config/demsweep/worker.env}
if [ -r "$env_file" ]; then
    set -a
    # shellcheck source=/dev/null
    . "$env_file"
    set +a
fi

: "${DEMSWEEP_SERVER:?set DEMSWEEP_SERVER (e.g. http://login1:8080) in $env_file or export it before sbatch}"
: "${DEMSWEEP_TOKEN:?set DEMSWEEP_TOKEN (a work token) in $env_file or export it before sbatch}"
export DEMSWEEP_SERVER DEMSWEEP_TOKEN

if [ -n "${DEMSWEEP_BIN:-}" ]; then
    [ -x "$DEMSWEEP_BIN" ] || { echo "DEMSWEEP_BIN=$DEMSWEEP_BIN is not an executable on $(hostname -s)" >&2; exit 2; }
    PATH="$(dirname "$DEMSWEEP_BIN"):$PATH"
fi
command -v demsweep > /dev/null || {
    echo "demsweep is not on PATH on $(hostname -s): set DEMSWEEP_BIN to the binary on a shared file system (in $env_file)" >&2
    exit 2
}

# Settled beds on node-local scratch, shared by the tasks on the same node.
SCRATCH="${SLURM_TMPDIR:-${TMPDIR:-/tmp}}"
BEDS="$SCRATCH/demsweep-beds-$USER"
mkdir -p "$BEDS"

# The worker runs as a child so that this script can pass the time limit's SIGTERM on, wait
# for the checkpoint and the lease to be given back, then requeue the task.
stopped=0
demsweep worker \
    --threads "${SLURM_CPUS_PER_TASK:-1}" \
    --name "${SLURM_ARRAY_JOB_ID:-$SLURM_JOB_ID}_${SLURM_ARRAY_TASK_ID:-0}@$(hostname -s)" \
    --idle-exit "${DEMSWEEP_IDLE_EXIT:-600}" \
    --bed-cache "$BEDS" &
worker=$!
trap 'stopped=1; kill -TERM "$worker" 2>/dev/null' TERM
status=0
wait "$worker" || status=$?
if [ "$stopped" = 1 ]; then
    status=0  # the first wait ended with the signal; this one with the worker's own exit
    wait "$worker" || status=$?
    if [ "${DEMSWEEP_REQUEUE:-1}" = 1 ]; then
        echo "time limit: worker stopped (status $status), requeueing task $SLURM_JOB_ID"
        scontrol requeue "$SLURM_JOB_ID"
    fi
fi
exit "$status"
