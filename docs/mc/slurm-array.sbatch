#!/bin/bash
# Slurm job array: 16 shards of a 1000-run batch. Each task reads SLURM_ARRAY_TASK_ID /
# SLURM_ARRAY_TASK_COUNT (tagloop subtracts SLURM_ARRAY_TASK_MIN, so --array=1-16 works too).
#SBATCH --job-name=tagloop-mc
#SBATCH --array=0-15
#SBATCH --cpus-per-task=2
#SBATCH --time=00:30:00
#SBATCH --output=mc-%A_%a.log
set -euo pipefail
OUT=${OUT:-$PWD/mc-circle}
tagloop mc circle --runs 1000 --sweep docs/mc/sweep-random.toml --out "$OUT"
# After the array finishes (e.g. sbatch --dependency=afterok:$SLURM_ARRAY_JOB_ID):
#   tagloop mc merge "$OUT"
