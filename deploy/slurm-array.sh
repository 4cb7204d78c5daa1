#!/bin/bash
# A folder of captures on Slurm: a job array of one task per capture, each task one hmcpso-master
# with its local workers on the task's cores, then a summary job once every task has ended
# (docs/deploy.md, "Slurm").
#
#   bash deploy/slurm-array.sh CAPTURES OUTROOT [hmcpso-master options]
#   e.g. bash deploy/slurm-array.sh /shared/trials /shared/trials-tracked --iterations 30
#
# Run with bash on the login node (hmcpso on the PATH, CAPTURES and OUTROOT on the shared file
# system), it lists the captures once (OUTROOT/captures.tsv: every task reads its capture from it
# by index), submits this script as the array (at most MAX_PARALLEL tasks at a time, default 50),
# and a summary job that runs after the array whatever its tasks' exit (afterany). sbatch exports
# the submitting shell's environment, so an activated venv or module travels with the tasks.
# Running the same command again resubmits: finished captures are skipped, interrupted ones
# resume from their journal, failed ones are tried again.
#SBATCH --job-name=hmcpso-batch
#SBATCH --array=0-0
#SBATCH --ntasks=1
#SBATCH --cpus-per-task=4
#SBATCH --mem=4G
#SBATCH --time=04:00:00
#SBATCH --signal=B:TERM@120
#SBATCH --output=hmcpso-batch-%A_%a.log
# --array is set at submission (0 to captures - 1). 4 cores: the master and 3 workers, one per
# sub-swarm (--local auto sizes them to the task's cores). --signal: SIGTERM two minutes before
# the time limit, so the master stops its workers with every finished frame journaled.
set -euo pipefail

if [ -z "${SLURM_ARRAY_TASK_ID:-}" ]; then
    usage="usage: bash $0 CAPTURES OUTROOT [hmcpso-master options]"
    CAPTURES=${1:?$usage}
    OUTROOT=${2:?$usage}
    shift 2
    N=$(hmcpso batch list "$CAPTURES" --out "$OUTROOT" --count)
    ARRAY_JOB=$(sbatch --parsable --array="0-$((N - 1))%${MAX_PARALLEL:-50}" "$0" "$OUTROOT" "$@")
    ARRAY_JOB=${ARRAY_JOB%%;*}  # --parsable prints JOBID or JOBID;CLUSTER
    SUMMARY_JOB=$(sbatch --parsable --dependency="afterany:$ARRAY_JOB" --job-name=hmcpso-batch-summary \
        --cpus-per-task=1 --mem=1G --time=00:30:00 --output="$OUTROOT/summary-%j.log" \
        --wrap="hmcpso batch summary $(printf '%q' "$OUTROOT")")
    echo "$N captures: array job $ARRAY_JOB, summary job ${SUMMARY_JOB%%;*} -> $OUTROOT/summary.md"
    exit 0
fi

# An array task: track capture $SLURM_ARRAY_TASK_ID of the list (hmcpso batch track reads the
# index from the variable). exec, so that Slurm's SIGTERM reaches it, and through it the master.
OUTROOT=${1:?this array task needs OUTROOT (submit with: bash deploy/slurm-array.sh CAPTURES OUTROOT)}
shift
exec hmcpso batch track "$OUTROOT" -- "$@"
