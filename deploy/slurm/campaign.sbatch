#!/usr/bin/env bash
# A birotor campaign as a Slurm job array: one shard per array task, every shard its own output
# folder, then one merge. The shard index is SLURM_ARRAY_TASK_ID - SLURM_ARRAY_TASK_MIN of
# SLURM_ARRAY_TASK_COUNT (birotor reads them itself; no --shard flag needed).
#
#   sbatch --array=0-99 deploy/slurm/campaign.sbatch            # 100 shards
#   # when all are done (or chain it: sbatch --dependency=afterok:<jobid> ...):
#   birotor campaign merge out/campaign-slurm/shard-* --out out/campaign-slurm/merged
#
# RUNS is the whole campaign's run count (each shard flies every K-th run of it), SEED its seed.
#SBATCH --job-name=birotor-campaign
#SBATCH --cpus-per-task=4
#SBATCH --time=01:00:00
#SBATCH --output=out/campaign-slurm/log-%A_%a.txt
set -euo pipefail
RUNS="${RUNS:-1000000}"
SEED="${SEED:-1}"
SPEC="${SPEC:-config/campaign.toml}"
OUT="${OUT:-out/campaign-slurm}"
BIROTOR="${BIROTOR:-target/release/birotor}"
mkdir -p "$OUT"
exec "$BIROTOR" campaign --spec "$SPEC" --runs "$RUNS" --seed "$SEED" \
    --jobs "${SLURM_CPUS_PER_TASK:-1}" --out "$OUT/shard-${SLURM_ARRAY_TASK_ID}"
