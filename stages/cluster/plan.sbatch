#!/usr/bin/env bash
#SBATCH --job-name=doppler-plan
#SBATCH --array=0-17
#SBATCH --ntasks=1
#SBATCH --cpus-per-task=2
#SBATCH --gres=gpu:1
#SBATCH --mem=16G
#SBATCH --time=04:00:00
#SBATCH --requeue
# One array task = one (seed, method): task i plans with SEEDS[i / M] and METHODS[i % M]
# (M methods) every evaluation task of the env from STARTS seeded starts into
# DIR/seed-S/plans-M.jsonl (the paper's planning column; the stream the rollouts run). A method
# spec M+V (a plan variant) plans --method M with V's extra flags on M's models. A stream is
# skipped when it is there and not older than a model its method plans with (the local
# pipeline's rule); an out-of-date one is replanned with --force.
source "${DOPPLER_ROOT:?set by submit.sh}/stages/cluster/lib.sh"
cl_load
read -ra seeds_a <<< "$SEEDS"
read -ra methods_a <<< "$RUN_METHODS"
i=$(cl_array_index)
m=${#methods_a[@]}
seed=$(cl_nth $(( i / m )) "${seeds_a[@]}")
method=$(cl_nth $(( i % m )) "${methods_a[@]}")
run="$OUT/seed-$seed"
plans="$run/plans-$method.jsonl"
pl_query_registry  # which models the method plans with (METHOD_TRAINS, ROLE_FILE)
cl_plan_inputs "$method" "$run"
done_already "$plans" "${CL_INPUTS[@]}" && exit 0
mapfile -t ltl < <(cl_eval_flags)
subset=()
[[ -n "${TASKS:-}" ]] && subset=(--tasks "$TASKS")
read -ra extra <<< "$(pl_plan_flags "$method")"
cl_step "plan $method seed $seed" "$DOPPLER" plan "${ltl[@]}" "${subset[@]}" --env "$ENV" \
  --models "$run" --method "$(pl_method "$method")" --starts "$RUN_STARTS" --seed "$seed" \
  --device "$DEVICE" --threads 1 "${extra[@]}" -o "$plans" $PL_REPLACE
