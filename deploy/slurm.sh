#!/bin/bash
# hmcpso-dist on a Slurm allocation: the master on the first node, one worker per other task.
#   CAPTURE=/shared/captures/walk sbatch deploy/slurm.sh
# Keys live on the shared file system (made once); the master binds its node's address.
#SBATCH --job-name=hmcpso
#SBATCH --ntasks=4
#SBATCH --cpus-per-task=1
#SBATCH --time=02:00:00
#SBATCH --output=hmcpso-%j.log
set -euo pipefail

CAPTURE=${CAPTURE:?set CAPTURE to a capture folder on the shared file system}
OUT=${OUT:-$SLURM_SUBMIT_DIR/result-$SLURM_JOB_ID}
KEYS=${KEYS:-$SLURM_SUBMIT_DIR/hmcpso-keys}
PORT=${PORT:-5750}
WORKERS=$((SLURM_NTASKS - 1))

MASTER_NODE=$(scontrol show hostnames "$SLURM_JOB_NODELIST" | head -n 1)
MASTER_ADDR=$(srun --nodes=1 --ntasks=1 --nodelist="$MASTER_NODE" hostname -I | awk '{print $1}')
[ -f "$KEYS/master.key" ] || hmcpso keys generate "$KEYS"
export OPENBLAS_NUM_THREADS=1

srun --exact --nodes=1 --ntasks=1 --nodelist="$MASTER_NODE" \
    hmcpso-master "$CAPTURE" --out "$OUT" --resume --expect-workers "$WORKERS" \
    --bind "tcp://$MASTER_ADDR:$PORT" --keys "$KEYS" &
MASTER=$!
srun --exact --ntasks="$WORKERS" \
    hmcpso-worker --master "tcp://$MASTER_ADDR:$PORT" --keys "$KEYS" --master-timeout 120 &
WORKER_STEP=$!
wait "$MASTER"
wait "$WORKER_STEP" || true   # the workers exit when the master says bye (or is gone)
