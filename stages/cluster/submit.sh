#!/usr/bin/env bash
# Submit one env's DOPPLER pipeline to SLURM as dependent jobs, or run the same job scripts
# here (--local, or automatically when there is no sbatch):
#
#   collect.sbatch  array, COLLECT_SHARDS tasks: collect + label one shard (task 0: closure)
#   train.sbatch    array, one task per seed, afterok collect: the models the methods need,
#                   each under torchrun (--nodes x --gpus processes, DDP)
#   plan.sbatch     array, seeds x methods tasks, afterok train: one plan stream each
#   rollout.sbatch  one array per (seed, method, condition), ROLLOUT_SHARDS tasks each,
#                   afterok plan: one rollout shard each (--shard from the array, --resume)
#   report.sbatch   one job, afterok every rollout array: merge the shards, write the report
#
#   stages/cluster/submit.sh --domain maze2d --env maze2d-medium --preset paper --out runs/paper \
#     --seeds "0 1 2" --methods all --gpus 4 -- --partition gpu --account myproj
#   stages/cluster/submit.sh --local --domain maze2d --preset tiny --out /tmp/c --tasks 1
#
# Flags:
#   --domain maze2d|pusht|quadruped   which pipeline (stages/DOMAIN.sh's tables and tasks)
#   --env ENV            one env of the domain (default: the domain's first; quadruped: submit
#                        once per room, each with its own --out)
#   --preset tiny|small|paper, --out DIR, --seeds "0 1 2", --methods "M ..."|all, --tasks N,
#   --starts N, --collect-steps N, --diffusion-steps N, --critic-steps N, --video N,
#   --no-perturb, --control-noise X (quadruped)   as in stages/DOMAIN.sh --help
#   --critic-flags "FLAGS"   train-critic's flags instead of the domain's CRITIC_FLAGS table,
#                        as in stages/DOMAIN.sh --help (e.g. "--steps 12000": rows only)
#   --option-model-flags "FLAGS"   train-diffusion's flags of the option model instead of the
#                        domain's DIFFUSION_FLAGS table, as in stages/DOMAIN.sh --help
#   --collect-shards N   collect array size (default 8)
#   --rollout-shards N   tasks of each rollout array (default 32; at most the stream's chunks:
#                        ceil(tasks x starts / --rollout-batch))
#   --rollout-batch N    episodes run together in one rollout chunk (default 64, plan's batch)
#   --nodes N            nodes per training task (default 1; torchrun's --nnodes)
#   --gpus N             GPUs per node = training processes per node (default 1; 0: CPU only,
#                        no --gres requested)
#   --device auto|cpu|cuda   where training, planning and rollouts run (default auto)
#   --threads N          torch threads per training process (default: torch's)
#   --local              run the job scripts here, array indices one after another (or
#                        --local-jobs at a time), torchrun --standalone when --gpus > 1
#   --local-jobs N       array tasks run at the same time in --local mode (default 1)
#   --dry-run            print the sbatch commands instead of submitting them, and on stderr
#                        what the jobs will skip or redo (as stages/DOMAIN.sh --dry-run)
#   -- ARGS              passed to every sbatch (partition, account, qos, ...)
#
# Writes DIR/cluster.env (the run's settings, read by every job), DIR/slurm/ (job logs),
# DIR/jobs.tsv (job ids); the artifacts are the local pipeline's (stages/lib/pipeline.sh)
# except the dataset, DIR/data/part-*.zarr, and the rollout shards, DIR/seed-S/*.parts/.
set -euo pipefail

root=$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)
here="$root/stages/cluster"
usage_error() { echo "submit.sh: $* (try --help)" >&2; exit 2; }

domain="" c_env="" c_preset=small c_out="" c_seeds="0" c_methods="" c_tasks="" c_starts=""
c_collect="" c_dsteps="" c_csteps="" c_video=2 c_perturb=1 c_noise="" c_cflags=() c_oflags=()
collect_shards=8 rollout_shards=32 rollout_batch=64 nodes=1 gpus=1 device=auto c_threads=""
local_mode="" local_jobs=1 dry=0 sbatch_args=()
while [[ $# -gt 0 ]]; do
  case "$1" in
    -h|--help) sed -n '2,46p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
    --local) local_mode=1; shift; continue ;;
    --dry-run) dry=1; shift; continue ;;
    --no-perturb) c_perturb=0; shift; continue ;;
    --) shift; sbatch_args=("$@"); break ;;
  esac
  [[ $# -ge 2 ]] || usage_error "$1 needs a value"
  case "$1" in
    --domain) domain=$2 ;; --env) c_env=$2 ;; --preset) c_preset=$2 ;; --out) c_out=$2 ;;
    --seeds) c_seeds=$2 ;; --methods) c_methods=$2 ;; --tasks) c_tasks=$2 ;;
    --starts) c_starts=$2 ;; --collect-steps) c_collect=$2 ;; --diffusion-steps) c_dsteps=$2 ;;
    --critic-steps) c_csteps=$2 ;; --video) c_video=$2 ;; --control-noise) c_noise=$2 ;;
    --critic-flags) c_cflags=(--critic-flags "$2") ;;
    --option-model-flags) c_oflags=(--option-model-flags "$2") ;;
    --collect-shards) collect_shards=$2 ;; --rollout-shards) rollout_shards=$2 ;;
    --rollout-batch) rollout_batch=$2 ;; --nodes) nodes=$2 ;; --gpus) gpus=$2 ;;
    --device) device=$2 ;; --threads) c_threads=$2 ;; --local-jobs) local_jobs=$2 ;;
    *) usage_error "unknown argument '$1'" ;;
  esac
  shift 2
done
case "$domain" in maze2d|pusht|quadruped) ;; "") usage_error "--domain is required" ;;
  *) usage_error "--domain must be maze2d, pusht or quadruped, got '$domain'" ;; esac
case "$device" in auto|cpu|cuda) ;; *) usage_error "--device must be auto, cpu or cuda" ;; esac
for v in collect_shards rollout_shards rollout_batch nodes local_jobs; do
  [[ ${!v} =~ ^[0-9]+$ ]] && (( ${!v} >= 1 )) ||
    usage_error "--${v//_/-} must be a positive integer, got '${!v}'"
done
[[ $gpus =~ ^[0-9]+$ ]] || usage_error "--gpus must be an integer >= 0, got '$gpus'"
if [[ -z "$local_mode" ]] && ! command -v sbatch >/dev/null 2>&1 && (( ! dry )); then
  echo "submit.sh: no sbatch here: running the jobs locally (--local)" >&2
  local_mode=1
fi

# The domain's declarations and the pipeline's flag checks and method resolution.
# shellcheck source=/dev/null
source "$root/stages/$domain.sh"
# shellcheck source=/dev/null
source "$here/lib.sh"
wrapper_args=(--preset "$c_preset" --seeds "$c_seeds" --video "$c_video")
[[ -n "$c_env" ]] && wrapper_args+=(--env "$c_env")
for pair in "tasks:$c_tasks" "starts:$c_starts" "methods:$c_methods" "collect-steps:$c_collect" \
            "diffusion-steps:$c_dsteps" "critic-steps:$c_csteps" "control-noise:$c_noise" \
            "threads:$c_threads"; do
  [[ -n "${pair#*:}" ]] && wrapper_args+=("--${pair%%:*}" "${pair#*:}")
done
(( c_perturb )) || wrapper_args+=(--no-perturb)
wrapper_args+=("${c_cflags[@]}" "${c_oflags[@]}")
PIPELINE_NAME="cluster/submit.sh ($domain)"
pl_parse_flags "${wrapper_args[@]}"
threads=$c_threads
[[ "$env" != both ]] || usage_error "--env: one room per submission (quadruped-lab or" \
  "quadruped-office, each with its own --out)"
if [[ -z "${DOPPLER:-}" ]]; then
  if command -v doppler >/dev/null 2>&1; then DOPPLER=doppler
  else DOPPLER="$root/.venv/bin/doppler"; fi
fi
command -v "$DOPPLER" >/dev/null 2>&1 || { echo "submit.sh: no doppler command" >&2; exit 1; }
DOPPLER=$(command -v "$DOPPLER")
cur_env=$env
methods=${methods:-$(pl_value METHODS)}
pl_query_registry
pl_resolve_methods "$methods"
pl_needed_roles
pl_check_variants "$env"
out=${c_out:-runs/cluster-$env-$preset}
PL_RETRAIN_HINT="$PL_CLUSTER_RETRAIN_HINT" pl_check_models "$out" "$out/data"  # before any job
mkdir -p "$out/slurm" "$out/logs"
out=$(cd "$out" && pwd)
[[ -f "$out/timings.tsv" ]] || printf 'stage\tseconds\n' > "$out/timings.tsv"
starts=${starts:-$(pl_value STARTS)}
collect_steps=${collect_steps:-$(pl_value COLLECT_STEPS)}
if [[ -z "$local_mode" && $device == auto && $gpus == 0 ]]; then device=cpu; fi

# Records of each plan stream (eval tasks x starts) and the rollout chunks they make: a shard
# without a chunk would fail, so the rollout arrays have at most that many tasks.
TRAIN_TASKS="" EVAL_TASKS=()
domain_tasks "$env" "$out"
n_records=0
for f in "${EVAL_TASKS[@]}"; do
  n=$(grep -cvE '^[[:space:]]*(#|$)' "$f" || true)
  [[ -n "$tasks" ]] && (( n > tasks )) && n=$tasks
  n_records=$(( n_records + n * starts ))
done
n_chunks=$(( (n_records + rollout_batch - 1) / rollout_batch ))
if (( rollout_shards > n_chunks )); then
  echo "submit.sh: note: $n_records records per plan stream make $n_chunks chunk(s) of" \
    "$rollout_batch: --rollout-shards $rollout_shards -> $n_chunks" >&2
  rollout_shards=$n_chunks
fi

cfg="$out/cluster.env"
{
  echo "# written by stages/cluster/submit.sh; read by every job of this run"
  for kv in "DOPPLER_ROOT=$root" "DOPPLER=$DOPPLER" "DOMAIN=$domain" "ENV=$env" \
            "PRESET=$preset" "OUT=$out" "SEEDS=$seeds" "RUN_METHODS=$methods" "NEEDED=$NEEDED" \
            "TASKS=$tasks" "RUN_STARTS=$starts" "RUN_COLLECT_STEPS=$collect_steps" \
            "COLLECT_SHARDS=$collect_shards" "ROLLOUT_SHARDS=$rollout_shards" \
            "ROLLOUT_BATCH=$rollout_batch" "DIFFUSION_STEPS=$diffusion_steps" \
            "CRITIC_STEPS=$critic_steps" "CRITIC_FLAGS_SET=${critic_flags+1}" \
            "CRITIC_FLAGS_GIVEN=${critic_flags:-}" \
            "OPTION_MODEL_FLAGS_SET=${option_model_flags+1}" \
            "OPTION_MODEL_FLAGS_GIVEN=${option_model_flags:-}" "VIDEO=$video" "PERTURB=$perturb" \
            "CONTROL_NOISE=$control_noise" "NPROC=$(( gpus > 0 ? gpus : 1 ))" \
            "DEVICE=$device" "THREADS=${threads}"; do
    printf '%s=%q\n' "${kv%%=*}" "${kv#*=}"
  done
} > "$cfg"
export CLUSTER_CONFIG=$cfg DOPPLER_ROOT=$root

read -ra seeds_a <<< "$seeds"
read -ra methods_a <<< "$methods"
conditions=nominal
(( perturb )) && conditions+=" perturb"
[[ -n "$control_noise" ]] && conditions+=" noise"
n_seeds=${#seeds_a[@]} n_methods=${#methods_a[@]}
echo "== $domain $env --preset $preset: ${n_seeds} seed(s) x ${n_methods} method(s)" \
  "($methods) x conditions ($conditions); models: $NEEDED; out $out" >&2

if [[ -n "$local_mode" ]]; then
  # local_array SCRIPT COUNT ARGS...: the array's tasks here, as SLURM would number them.
  local_array() {
    local script=$1 count=$2; shift 2
    local i pids=() failed=0
    for (( i = 0; i < count; i++ )); do
      env -u SLURM_JOB_ID -u SLURM_NNODES -u SLURM_JOB_NODELIST SLURM_ARRAY_TASK_ID="$i" \
        SLURM_ARRAY_TASK_COUNT="$count" SLURM_ARRAY_TASK_MIN=0 bash "$here/$script" "$@" &
      pids+=("$!")
      if (( ${#pids[@]} >= local_jobs )); then
        wait "${pids[0]}" || failed=1
        pids=("${pids[@]:1}")
      fi
    done
    local p
    for p in "${pids[@]}"; do wait "$p" || failed=1; done
    (( ! failed )) || { echo "submit.sh: error: $script $* failed" >&2; exit 1; }
  }
  t0=$SECONDS
  local_array collect.sbatch "$collect_shards"
  local_array train.sbatch "$n_seeds"
  local_array plan.sbatch $(( n_seeds * n_methods ))
  for seed in "${seeds_a[@]}"; do
    for method in "${methods_a[@]}"; do
      for cond in $conditions; do local_array rollout.sbatch "$rollout_shards" "$seed" "$method" "$cond"; done
    done
  done
  env -u SLURM_JOB_ID bash "$here/report.sbatch"
  echo "== local run done in $((SECONDS - t0)) s: $out/report/report.md" >&2
  exit 0
fi

# --dry-run: what the jobs will find, with the local pipeline's stderr lines (done_already, and
# what this run remakes, as its own dry run): every model, plan stream, rollout part and merged
# rollout that is there is skipped, or redone when older than a file it was made from.
if (( dry )); then
  stages_run=0
  for seed in "${seeds_a[@]}"; do
    run="$out/seed-$seed"
    for role in $NEEDED; do
      cl_model_inputs "$role" "$run"
      done_already "$run/${ROLE_FILE[$role]}" "${CL_INPUTS[@]}" || true
    done
    for method in "${methods_a[@]}"; do
      cl_plan_inputs "$method" "$run"
      done_already "$run/plans-$method.jsonl" "${CL_INPUTS[@]}" || true
      for cond in $conditions; do
        name=$(cl_rollout_name "$method" "$cond")
        for (( i = 0; i < rollout_shards; i++ )); do
          done_already "$run/$name.parts/$(cl_part "$i" "$rollout_shards")" \
            "$run/plans-$method.jsonl" || true
        done
        cl_merge_inputs "$run" "$name" "$rollout_shards"
        done_already "$run/$name.zarr" "${CL_INPUTS[@]}" || true
      done
    done
  done
fi

# SLURM: submit with dependencies (afterok: a job starts when the ones it needs succeeded).
common=(--parsable "--export=ALL,CLUSTER_CONFIG=$cfg,DOPPLER_ROOT=$root"
        "--output=$out/slurm/%x-%A_%a.out" "${sbatch_args[@]}")
gres=(); (( gpus > 0 )) || gres=(--gres=none)
n_jobs=0
submit() {  # submit NAME SBATCH-ARGS...: sets JOB to the job id
  local name=$1; shift
  n_jobs=$((n_jobs + 1))
  if (( dry )); then
    echo "sbatch ${common[*]} $*"
    JOB="J$n_jobs"
  else
    JOB=$(sbatch "${common[@]}" "$@")
    JOB=${JOB%%;*}
    printf '%s\t%s\n' "$name" "$JOB" >> "$out/jobs.tsv"
  fi
}
submit collect --array=0-$((collect_shards - 1)) "$here/collect.sbatch"
j_collect=$JOB
train_res=(--nodes="$nodes")
if (( gpus > 0 )); then train_res+=(--gres="gpu:$gpus"); else train_res+=(--gres=none); fi
submit train --array=0-$((n_seeds - 1)) --dependency="afterok:$j_collect" \
  "${train_res[@]}" "$here/train.sbatch"
j_train=$JOB
submit plan --array=0-$((n_seeds * n_methods - 1)) --dependency="afterok:$j_train" \
  "${gres[@]}" "$here/plan.sbatch"
j_plan=$JOB
rollouts=()
for seed in "${seeds_a[@]}"; do
  for method in "${methods_a[@]}"; do
    for cond in $conditions; do
      submit "rollout $seed $method $cond" --array=0-$((rollout_shards - 1)) \
        --dependency="afterok:$j_plan" "$here/rollout.sbatch" "$seed" "$method" "$cond"
      rollouts+=("$JOB")
    done
  done
done
submit report --dependency="afterok:$(IFS=:; echo "${rollouts[*]}")" "$here/report.sbatch"
j_report=$JOB
echo "== $n_jobs jobs: collect $j_collect (${collect_shards} tasks), train $j_train" \
  "(${n_seeds}), plan $j_plan ($((n_seeds * n_methods))), ${#rollouts[@]} rollout arrays" \
  "(${rollout_shards} tasks each), report $j_report" >&2
