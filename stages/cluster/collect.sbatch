#!/usr/bin/env bash
#SBATCH --job-name=doppler-collect
#SBATCH --array=0-7
#SBATCH --ntasks=1
#SBATCH --cpus-per-task=1
#SBATCH --mem=8G
#SBATCH --time=02:00:00
#SBATCH --requeue
# One array task = one shard of the dataset: `doppler collect --shard I/N` (I, N from
# SLURM_ARRAY_TASK_ID / SLURM_ARRAY_TASK_COUNT, which doppler reads itself) writes
# DIR/data/part-IIII-of-NNNN.zarr, then `doppler label` labels that part. Task 0 also builds
# the training closure (DIR/closure.json). Training reads DIR/data/ as one dataset.
# Submitted by submit.sh (which sets --array=0-(COLLECT_SHARDS-1) and CLUSTER_CONFIG).
source "${DOPPLER_ROOT:?set by submit.sh}/stages/cluster/lib.sh"
cl_load
i=$(cl_array_index)
n=${SLURM_ARRAY_TASK_COUNT:?}
(( n == COLLECT_SHARDS )) || cl_die "array of $n tasks, the run has COLLECT_SHARDS=$COLLECT_SHARDS"
part="$data/$(cl_part "$i" "$n")"
if [[ ! -e "$part/data/labels" ]]; then  # a part without labels did not finish: redo it
  cl_step "collect shard $i/$n" "$DOPPLER" collect --env "$ENV" --steps "$RUN_COLLECT_STEPS" \
    --seed 0 -o "$data" --force
  cl_step "label shard $i/$n" "$DOPPLER" label "$part"
fi
if (( i == 0 )) && [[ ! -e "$closure" ]]; then
  TRAIN_TASKS="" EVAL_TASKS=()
  domain_tasks "$ENV" "$OUT"
  cl_step closure "$DOPPLER" closure "$TRAIN_TASKS" --env "$ENV" -o "$closure"
fi
