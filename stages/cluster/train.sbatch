#!/usr/bin/env bash
#SBATCH --job-name=doppler-train
#SBATCH --array=0-2
#SBATCH --nodes=1
#SBATCH --ntasks-per-node=1
#SBATCH --gres=gpu:4
#SBATCH --cpus-per-task=16
#SBATCH --mem=64G
#SBATCH --time=24:00:00
#SBATCH --requeue
#SBATCH --signal=B:TERM@300
# One array task = one model seed (SEEDS[SLURM_ARRAY_TASK_ID]): trains, in order, the models
# the requested methods need (NEEDED, from `doppler methods` at submission)
# into DIR/seed-S/, each role into its file there (diffusion.pt, critic.pt, ...).
# Each training runs under torchrun: NPROC processes per node (DDP; one per GPU) on
# SLURM_NNODES nodes (submit.sh --nodes/--gpus), rendezvous on the first node; rank 0 writes.
# A model is skipped when it is there and not older than the models its training reads (the
# critic's option model), as the local pipeline skips it; a training passes --resume when its
# state (MODEL.train.pt) is newer than those, so a requeued or pre-empted task (SIGTERM saves
# the training state) continues where it stopped, and --force for an out-of-date model
# (pl_resume_flags: the local pipeline's flags).
source "${DOPPLER_ROOT:?set by submit.sh}/stages/cluster/lib.sh"
cl_load
# A TERM to the batch shell (--signal=B:TERM before the time limit, pre-emption) goes on to the
# training process (doppler, or srun -> torchrun -> its workers), which saves its state and
# exits; the next submission continues it with --resume.
forward_term() {
  local pid child
  for pid in $(jobs -pr); do
    for child in $(ps -o pid= --ppid "$pid" 2>/dev/null); do kill -TERM "$child" 2>/dev/null || true; done
  done
  wait || true
  exit 143
}
trap forward_term TERM
read -ra seeds_a <<< "$SEEDS"
seed=$(cl_nth "$(cl_array_index)" "${seeds_a[@]}")
run="$OUT/seed-$seed"
mkdir -p "$run"
common=(--preset "$PRESET" --seed "$seed" --device "$DEVICE")
[[ -n "${THREADS:-}" ]] && common+=(--threads "$THREADS")
train() {  # NAME OUTPUT CMD...: one model (CMD then PL_RUN_FLAGS)
  local name=$1 output=$2; shift 2
  cl_step "$name seed $seed" "$@" "${PL_RUN_FLAGS[@]}" &
  wait $!
  pl_write_record "$output"  # MODEL.cmd, as the local pipeline records it
}
# Every role's file, training command and the models it reads (doppler methods, through
# pl_query_registry); the commands and flags are the local pipeline's (pl_train_command,
# pl_role_flags). The trainings without DDP (train-regressor) run as one process.
pl_query_registry
for role in $NEEDED; do
  pl_role_flags "$role" "${DIFFUSION_STEPS:-}" "${CRITIC_STEPS:-}"
  pl_train_command "$role" "$run"
  pl_record "$OUT" "$seed"
  model="$run/${ROLE_FILE[$role]}"
  PL_RETRAIN_HINT="$PL_CLUSTER_RETRAIN_HINT" pl_check_model "$model"
  cl_model_inputs "$role" "$run"
  done_already "$model" "${CL_INPUTS[@]}" && continue
  pl_resume_flags "${model%.pt}.train.pt" "${CL_INPUTS[@]}"
  launch=(cl_launch)
  [[ ${ROLE_DDP[$role]} == yes ]] || launch=()
  train "train-$role" "$model" "${launch[@]}" "$DOPPLER" "${PL_CMD[@]}" \
    "${common[@]}" "${PL_FLAGS[@]}"
done
