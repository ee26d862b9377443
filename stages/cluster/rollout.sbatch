#!/usr/bin/env bash
#SBATCH --job-name=doppler-rollout
#SBATCH --array=0-31
#SBATCH --ntasks=1
#SBATCH --cpus-per-task=1
#SBATCH --mem=8G
#SBATCH --time=04:00:00
#SBATCH --requeue
# rollout.sbatch SEED METHOD CONDITION: one array = the rollout of one plan stream in one
# condition (nominal, perturb, noise); one array task = one shard: `doppler rollout --shard
# I/N` (I, N from SLURM_ARRAY_TASK_ID / SLURM_ARRAY_TASK_COUNT) runs the chunks I, I+N, ... of
# ROLLOUT_BATCH records into DIR/seed-S/rollout-M[-COND].parts/part-IIII-of-NNNN.zarr, with
# --resume: a requeued task skips the chunks it finished. report.sbatch merges the parts.
# A part is skipped when it is there and not older than the plan stream, and its chunks are
# resumed only when newer than the stream (the local pipeline's rule: done_already,
# pl_resume_flags); an out-of-date part is rerun with --force.
source "${DOPPLER_ROOT:?set by submit.sh}/stages/cluster/lib.sh"
cl_load
[[ $# -eq 3 ]] || cl_die "usage: rollout.sbatch SEED METHOD CONDITION"
seed=$1 method=$2 cond=$3
i=$(cl_array_index)
n=${SLURM_ARRAY_TASK_COUNT:?}
run="$OUT/seed-$seed"
name=$(cl_rollout_name "$method" "$cond")
parts="$run/$name.parts"
plans="$run/plans-$method.jsonl" part="$parts/$(cl_part "$i" "$n")"
done_already "$part" "$plans" && exit 0
pl_resume_flags "$parts/.${part##*/}.partial" "$plans"
flags=(--batch "$ROLLOUT_BATCH" --device "$DEVICE" --threads 1 "${PL_RUN_FLAGS[@]}")
read -ra extra <<< "$(pl_value ROLLOUT_FLAGS)"
flags+=("${extra[@]}")
case "$cond" in
  perturb) read -ra extra <<< "$(pl_value PERTURB_FLAGS)"; flags+=(--perturb "${extra[@]}") ;;
  noise) flags+=(--control-noise "$CONTROL_NOISE") ;;
esac
(( i == 0 && VIDEO > 0 )) && flags+=(--video "$VIDEO")  # videos of shard 0's first episodes
mkdir -p "$parts"
cl_step "rollout $method $cond seed $seed shard $i/$n" "$DOPPLER" rollout \
  "$plans" -o "$parts" "${flags[@]}"
