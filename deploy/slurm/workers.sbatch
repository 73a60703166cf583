#!/bin/bash
# demsweep workers as a Slurm job array, against a server on a login or service node.
#
#   # on the service node (listening beyond loopback, reachable from the compute nodes):
#   demsweep serve --db $HOME/demsweep/demsweep.db --listen 0.0.0.0:8080
#   demsweep token create --db $HOME/demsweep/demsweep.db --role work     # once; save it
#   # submit the workers with the server and the token in the environment:
#   export DEMSWEEP_SERVER=http://login1:8080 DEMSWEEP_TOKEN=ds_...
#   sbatch --array=0-31 slurm/workers.sbatch
#
# Every array task is one worker using all CPUs of its task. A worker exits by itself after
# DEMSWEEP_IDLE_EXIT seconds (default 600) with nothing to claim, so the array frees the
# nodes once the queue is empty. (The issue called this option exit-when-idle; the flag
# is --idle-exit.) Near the time limit Slurm sends SIGTERM (--signal below): the worker
# checkpoints, uploads the checkpoint and gives its lease back; another worker resumes.
#
#SBATCH --job-name=demsweep-worker
#SBATCH --array=0-7
#SBATCH --ntasks=1
#SBATCH --cpus-per-task=8
#SBATCH --mem-per-cpu=1G
#SBATCH --time=24:00:00
#SBATCH --signal=B:TERM@300
#SBATCH --output=demsweep-worker-%A_%a.out

set -euo pipefail

: "${DEMSWEEP_SERVER:?export DEMSWEEP_SERVER (e.g. http://login1:8080) before sbatch}"
: "${DEMSWEEP_TOKEN:?export DEMSWEEP_TOKEN (a work token) before sbatch}"
export DEMSWEEP_SERVER DEMSWEEP_TOKEN

# Settled beds on node-local scratch, shared by the tasks on the same node.
SCRATCH="${SLURM_TMPDIR:-${TMPDIR:-/tmp}}"
BEDS="$SCRATCH/demsweep-beds-$USER"
mkdir -p "$BEDS"

# exec: the worker is the batch step's shell, so it receives the --signal above.
exec demsweep worker \
    --threads "$SLURM_CPUS_PER_TASK" \
    --name "${SLURM_ARRAY_JOB_ID}_${SLURM_ARRAY_TASK_ID}@$(hostname -s)" \
    --idle-exit "${DEMSWEEP_IDLE_EXIT:-600}" \
    --bed-cache "$BEDS"
