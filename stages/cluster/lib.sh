# shellcheck shell=bash
# stages/cluster/lib.sh: what the job scripts of stages/cluster/ and submit.sh share (sourced,
# not run).
#
# A job script finds its run through $CLUSTER_CONFIG (DIR/cluster.env, written by submit.sh and
# exported to every job): the domain, env, preset, seeds, methods, shard counts and budgets. It
# sources the domain's wrapper (stages/DOMAIN.sh declares its preset tables and task files
# when sourced) and stages/lib/pipeline.sh, so a cluster run plans and rolls out exactly what
# the local pipeline would, into the same layout under DIR. A job skips a step whose output is
# up to date by the local pipeline's rule (done_already: make's, an output older than a file it
# was made from is redone, with the same one stderr line saying why) and resumes an unfinished
# one only from a state newer than its inputs (pl_resume_flags).
set -euo pipefail

cl_die() { echo "${0##*/}: error: $*" >&2; exit 1; }

# cl_load: read the run's config and the domain's declarations; sets the pipeline's globals.
cl_load() {
  [[ -n "${CLUSTER_CONFIG:-}" && -f "$CLUSTER_CONFIG" ]] ||
    cl_die "CLUSTER_CONFIG must name the cluster.env that stages/cluster/submit.sh wrote"
  # shellcheck source=/dev/null
  source "$CLUSTER_CONFIG"
  # shellcheck source=/dev/null
  source "$DOPPLER_ROOT/stages/$DOMAIN.sh"
  preset=$PRESET cur_env=$ENV out=$OUT force="" stages_run=0
  DOPPLER=${DOPPLER:-doppler}
  command -v "$DOPPLER" >/dev/null 2>&1 || cl_die "no doppler command ('$DOPPLER')"
  data="$OUT/data" closure="$OUT/closure.json"
  # submit.sh --critic-flags: train-critic's flags instead of the domain's CRITIC_FLAGS table
  if [[ -n "${CRITIC_FLAGS_SET:-}" ]]; then critic_flags=$CRITIC_FLAGS_GIVEN; fi
  # submit.sh --option-model-flags: the option model's instead of the DIFFUSION_FLAGS table
  if [[ -n "${OPTION_MODEL_FLAGS_SET:-}" ]]; then option_model_flags=$OPTION_MODEL_FLAGS_GIVEN; fi
  export DOPPLER
}

# cl_array_index: this array task's index (SLURM_ARRAY_TASK_ID - SLURM_ARRAY_TASK_MIN).
cl_array_index() {
  [[ -n "${SLURM_ARRAY_TASK_ID:-}" ]] || cl_die "not an array task (SLURM_ARRAY_TASK_ID unset)"
  echo $(( SLURM_ARRAY_TASK_ID - ${SLURM_ARRAY_TASK_MIN:-0} ))
}

# cl_nth N WORDS...: the N-th (0-based) of WORDS.
cl_nth() { local n=$1; shift; local a=("$@"); (( n < ${#a[@]} )) || cl_die "index $n out of range"
  echo "${a[$n]}"; }

# cl_part I N: the part name doppler gives shard I of N (artifacts.part_name).
cl_part() { printf 'part-%04d-of-%04d.zarr' "$1" "$2"; }

# cl_launch CMD...: run a training command on this allocation's processes: torchrun over
# NNODES x NPROC (one torchrun per node via srun, c10d rendezvous on the first node) under
# SLURM; `torchrun --standalone` locally with NPROC > 1; else the command itself.
cl_launch() {
  local nodes=${SLURM_NNODES:-1} nproc=${NPROC:-1}
  if (( nodes * nproc <= 1 )); then
    "$@"
  elif [[ -n "${SLURM_JOB_ID:-}" ]]; then
    local head
    head=$(scontrol show hostnames "$SLURM_JOB_NODELIST" | head -n 1)
    srun --nodes="$nodes" --ntasks-per-node=1 torchrun --nnodes="$nodes" \
      --nproc_per_node="$nproc" --rdzv_id="$SLURM_JOB_ID" --rdzv_backend=c10d \
      --rdzv_endpoint="$head:${RDZV_PORT:-29500}" --no-python "$@"
  else
    torchrun --standalone --nnodes=1 --nproc_per_node="$nproc" --no-python "$@"
  fi
}

# cl_step NAME CMD...: log, run and time one step of a job: its seconds into DIR/timings.tsv,
# its stdout into DIR/logs/NAME.out, its start and end (epoch seconds) into DIR/logs/NAME.span.
cl_step() {
  local name=$1; shift
  local t0=$SECONDS start=$EPOCHREALTIME slug
  slug=$(pl_slug "$name")
  echo "== $name" >&2
  mkdir -p "$OUT/logs"
  "$@" > "$OUT/logs/$slug.out"
  printf '%s\t%s\n' "$name" "$((SECONDS - t0))" >> "$OUT/timings.tsv"
  printf '%s %s\n' "$start" "$EPOCHREALTIME" > "$OUT/logs/$slug.span"
}

# What each output of a run is made from (the inputs done_already compares it with), shared by
# the jobs and submit.sh --dry-run; each sets CL_INPUTS (the first two from pl_query_registry's
# tables).
# cl_model_inputs ROLE RUN: the models ROLE's training reads (ROLE_NEEDS), in RUN.
cl_model_inputs() {
  local need
  CL_INPUTS=()
  for need in ${ROLE_NEEDS[$1]}; do CL_INPUTS+=("$2/${ROLE_FILE[$need]}"); done
}
# cl_plan_inputs METHOD RUN: the models METHOD's plan stream is made with (METHOD_TRAINS).
cl_plan_inputs() {
  local role
  CL_INPUTS=()
  for role in ${METHOD_TRAINS[$(pl_method "$1")]}; do CL_INPUTS+=("$2/${ROLE_FILE[$role]}"); done
}
# cl_merge_inputs RUN NAME N: the N rollout parts RUN/NAME.parts/ merges into RUN/NAME.zarr.
cl_merge_inputs() {
  local i
  CL_INPUTS=()
  for (( i = 0; i < $3; i++ )); do CL_INPUTS+=("$1/$2.parts/$(cl_part "$i" "$3")"); done
}

# cl_rollout_name METHOD COND: rollout-M, rollout-M-perturb, rollout-M-noise.
cl_rollout_name() {
  case "$2" in
    nominal) echo "rollout-$1" ;;
    perturb|noise) echo "rollout-$1-$2" ;;
    *) cl_die "unknown rollout condition '$2' (nominal, perturb, noise)" ;;
  esac
}

# cl_conditions: the rollout conditions of this run.
cl_conditions() {
  local c=nominal
  (( PERTURB )) && c+=" perturb"
  [[ -n "${CONTROL_NOISE:-}" ]] && c+=" noise"
  echo "$c"
}

# cl_eval_flags: the --ltl-file flags of the env's evaluation tasks (domain_tasks).
cl_eval_flags() {
  TRAIN_TASKS="" EVAL_TASKS=()
  domain_tasks "$ENV" "$OUT"
  local f
  for f in "${EVAL_TASKS[@]}"; do printf -- '--ltl-file\n%s\n' "$f"; done
}
