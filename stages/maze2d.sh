#!/usr/bin/env bash
# The Maze2d pipeline of DOPPLER, end to end, from the subcommands:
#   collect -> label -> closure of the TRAIN tasks -> (per seed) train-diffusion ->
#   train-critic -> plan (train + test tasks, per method) -> rollout (nominal and --perturb)
#   -> report (Table I layout, figures, videos).
# Everything the run makes goes under --out DIR (default runs/<env>-<preset>): the dataset and
# closure at the top, models, plan streams and rollout results in DIR/seed-S/, the report in
# DIR/report/, stage timings in DIR/timings.tsv.
#
#   stages/maze2d.sh --preset small --env maze2d-medium --seeds "0 1 2"
#   stages/maze2d.sh --preset tiny --tasks 3 --starts 1 --out /tmp/smoke      (seconds-scale)
#
# Flags (each overrides the preset):
#   --preset tiny|small|paper   sizes of data, models and evaluation (default small)
#   --out DIR                   output folder
#   --env maze2d-medium|maze2d-large
#   --seeds "0 1 2"             model seeds: one diffusion model + critic per seed, planned and
#                               rolled out with that seed; the report gives mean ± std
#   --starts N                  seeded start states per task (default 10; tiny 1)
#   --tasks N                   only the first N train and N test tasks (a quick subset)
#   --methods "doppler doppler-iid"
#   --collect-steps N, --diffusion-steps N, --critic-steps N   data and training budgets
#   --video N                   videos of the first N episodes of each rollout (default 2)
#   --jobs N                    rollouts run in parallel (default 2, one thread each)
#   --threads N                 torch threads of the training stages (default 1: on a shared
#                               2-core machine one thread trained 7x faster than two)
#   --no-perturb                skip the kidnapped-robot rollouts
#   --force                     overwrite outputs of an earlier run in DIR
set -euo pipefail

here=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
if [[ -z "${DOPPLER:-}" ]]; then
  if command -v doppler >/dev/null 2>&1; then DOPPLER=doppler
  else DOPPLER="$here/.venv/bin/doppler"; fi
fi

preset=small env=maze2d-medium seeds="0" out="" starts="" tasks="" methods=""
collect_steps="" diffusion_steps="" critic_steps="" video=2 jobs=2 threads=1 perturb=1 force=""
while [[ $# -gt 0 ]]; do
  case "$1" in
    --preset) preset=$2; shift 2 ;;
    --out) out=$2; shift 2 ;;
    --env) env=$2; shift 2 ;;
    --seeds) seeds=$2; shift 2 ;;
    --starts) starts=$2; shift 2 ;;
    --tasks) tasks=$2; shift 2 ;;
    --methods) methods=$2; shift 2 ;;
    --collect-steps) collect_steps=$2; shift 2 ;;
    --diffusion-steps) diffusion_steps=$2; shift 2 ;;
    --critic-steps) critic_steps=$2; shift 2 ;;
    --video) video=$2; shift 2 ;;
    --jobs) jobs=$2; shift 2 ;;
    --threads) threads=$2; shift 2 ;;
    --no-perturb) perturb=0; shift ;;
    --force) force=--force; shift ;;
    -h|--help) sed -n '2,30p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
    *) echo "maze2d.sh: unknown argument '$1' (try --help)" >&2; exit 2 ;;
  esac
done
case "$preset" in
  tiny)  : "${collect_steps:=4000}" "${starts:=1}" "${methods:=doppler doppler-iid}" ;;
  small) : "${collect_steps:=1000000}" "${starts:=10}" "${methods:=doppler doppler-iid}" ;;
  paper) : "${collect_steps:=2000000}" "${starts:=10}" "${methods:=doppler doppler-iid}" ;;
  *) echo "maze2d.sh: --preset must be tiny, small or paper" >&2; exit 2 ;;
esac
case "$env" in maze2d-medium|maze2d-large) ;; *)
  echo "maze2d.sh: --env must be maze2d-medium or maze2d-large" >&2; exit 2 ;;
esac
out=${out:-runs/$env-$preset}
train_tasks="$here/data/tasks/maze2d-until-train.txt"
test_tasks="$here/data/tasks/maze2d-until-test.txt"
mkdir -p "$out"
timings="$out/timings.tsv"
[[ -f "$timings" && -z "$force" ]] || printf 'stage\tseconds\n' > "$timings"

# stage NAME CMD...: run a command, time it, log it to stderr and timings.tsv.
stage() {
  local name=$1; shift
  local t0=$SECONDS
  echo "== $name" >&2
  "$@"
  printf '%s\t%s\n' "$name" "$((SECONDS - t0))" >> "$timings"
  echo "   $name: $((SECONDS - t0)) s" >&2
}
# done_already FILE: true (skip the stage) when FILE exists and --force was not given.
done_already() { [[ -z "$force" && -e "$1" ]]; }

subset=()
[[ -n "$tasks" ]] && subset=(--tasks "$tasks")
data="$out/data.zarr"
if ! done_already "$data"; then
  stage collect "$DOPPLER" collect --env "$env" --steps "$collect_steps" --seed 0 -o "$data" \
    $force >/dev/null
  stage label "$DOPPLER" label "$data" >/dev/null
fi
closure="$out/closure.json"
done_already "$closure" || stage closure "$DOPPLER" closure "$train_tasks" --env "$env" \
  -o "$closure" $force >/dev/null

diff_flags=(--preset "$preset" --threads "$threads" --seed)
crit_flags=(--preset "$preset" --threads "$threads")
[[ -n "$diffusion_steps" ]] && diff_flags=(--steps "$diffusion_steps" "${diff_flags[@]}")
[[ -n "$critic_steps" ]] && crit_flags+=(--steps "$critic_steps")

running=0
# bg CMD...: run in the background, at most --jobs at a time.
bg() {
  if (( running >= jobs )); then wait -n; running=$((running - 1)); fi
  "$@" &
  running=$((running + 1))
}

results=()
for seed in $seeds; do
  run="$out/seed-$seed"
  mkdir -p "$run"
  done_already "$run/diffusion.pt" || stage "train-diffusion seed $seed" \
    "$DOPPLER" train-diffusion "$data" -o "$run/diffusion.pt" "${diff_flags[@]}" "$seed" \
    $force >/dev/null
  done_already "$run/critic.pt" || stage "train-critic seed $seed" \
    "$DOPPLER" train-critic "$data" --diffusion "$run/diffusion.pt" --closure "$closure" \
    -o "$run/critic.pt" "${crit_flags[@]}" --seed "$seed" $force >/dev/null
  t0=$SECONDS  # plans run in the foreground while earlier rollouts run beside them
  for method in $methods; do
    plans="$run/plans-$method.jsonl"
    done_already "$plans" || stage "plan $method seed $seed" \
      "$DOPPLER" plan --ltl-file "$train_tasks" --ltl-file "$test_tasks" "${subset[@]}" \
      --env "$env" --models "$run" --method "$method" --starts "$starts" --seed "$seed" \
      -o "$plans" $force >/dev/null
    r="$run/rollout-$method.zarr"
    done_already "$r" || bg "$DOPPLER" rollout "$plans" -o "$r" --video "$video" \
      $force >/dev/null
    results+=("$r")
    if (( perturb )); then
      rp="$run/rollout-$method-perturb.zarr"
      done_already "$rp" || bg "$DOPPLER" rollout "$plans" --perturb -o "$rp" \
        --video "$video" $force >/dev/null
      results+=("$rp")
    fi
  done
  while (( running > 0 )); do wait -n; running=$((running - 1)); done
  printf '%s\t%s\n' "plans + rollouts seed $seed" "$((SECONDS - t0))" >> "$timings"
done
while (( running > 0 )); do wait -n; running=$((running - 1)); done

stage report "$DOPPLER" report "${results[@]}" -o "$out/report" --paper --force >/dev/null
echo "== done: report $out/report/report.md, summary $out/report/summary.json" >&2
ls -d "$out"/seed-*/rollout-*.zarr.videos 2>/dev/null | sed 's/^/   videos: /' >&2 || true
echo "   timings: $timings" >&2
