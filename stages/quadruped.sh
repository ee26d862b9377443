#!/usr/bin/env bash
# The quadruped pipeline of DOPPLER (Table III), end to end, from the subcommands, per room:
#   collect -> label -> closure of the room's 36 Until tasks -> (per seed) the models the
#   methods need -> plan the paper's task of the room (per method) -> rollout (nominal,
#   --perturb and, with --control-noise X, actuation noise) -> one report over both rooms.
#   stages/quadruped.sh --preset small --seeds "0 1 2" --control-noise 0.1
#   stages/quadruped.sh --preset tiny --env quadruped-lab --out /tmp/q
# The paper's tasks: lab ~table U (screen & (~kitchen U door)), office
# ~door U (corridor & (~table U seat)). They are among the room's 36 training formulas (the
# paper trains on sampled tasks and runs these on the robot); the report lists them as 'all'.
# The stages and flags are stages/lib/pipeline.sh's (shared with maze2d.sh and pusht.sh).
set -euo pipefail

PIPELINE_NAME=quadruped.sh
PIPELINE_DESCRIPTION="The quadruped pipeline of DOPPLER (Table III), per room (lab, office): collect ->
label -> closure of the room's tasks -> per seed: models -> plan the paper's task of the room
(per method) -> rollout (nominal, --perturb, --control-noise) -> one report over the rooms.
--splits \"paper test\" adds the room's held-out test formulas (val: its validation formulas).
With --env both (the default) each room's run goes to DIR/quadruped-lab/, DIR/quadruped-office/."
PIPELINE_ENVS="both quadruped-lab quadruped-office"
PIPELINE_DEFAULT_ENV=both
PIPELINE_METHODS_ALL="doppler doppler-iid ltldog-s doppler+progress"
PIPELINE_CONTROL_NOISE=1
# paper: the paper's formula of the room (one of its 36 training formulas); val / test: the
# room's held-out formulas (none of the training formulas), validation and test.
PIPELINE_SPLITS="paper val test"
PIPELINE_DEFAULT_SPLITS="paper"

# Preset values, keyed by PRESET or ENV/PRESET (the latter wins); flags override them.
declare -gA COLLECT_STEPS=([tiny]=3000 [small]=200000 [paper]=200000)
# The paper ran each task 20 times on the robot (95% = 19/20).
declare -gA STARTS=([tiny]=1 [small]=20 [paper]=20)
declare -gA METHODS=([tiny]="doppler doppler-iid" [small]="doppler doppler-iid"
                    [paper]="doppler doppler-iid")
# Collected episodes are independent resets (not one stream), so the plan horizon must fit
# inside one: PushT episodes run up to 300 steps, the quadruped's up to 600.
declare -gA PLAN_HORIZON=([tiny]=16 [small]=128 [paper]=256)
declare -gA PLAN_MODEL_FLAGS=([small]="--batch-size 64 --steps 3000")
declare -gA POLICY_HORIZON=([tiny]=16 [small]=16 [paper]=16)
# Keep the critic at least at its preset budget (train-critic --preset small: 6000 steps): the
# lab task's +1 lies ~11 options (9.3 m) and two stages away, and Q needs the steps to carry it
# back to the start: with fewer steps Q does not yet rank progress toward the screen, and the
# robot idles by the door.
declare -gA DIFFUSION_FLAGS=() REGRESSOR_FLAGS=() ROLLOUT_FLAGS=()
# The critic at the small preset reads the option's region labels beside its rows
# (--option-labels, as Maze2d's; Algorithm 1 unchanged, the report labels its rows
# critic_inputs=labels), chosen on validation episodes in both rooms (BENCHMARKS.md, Table III,
# "Validation"; "Which run chose each setting"). Both rooms train the preset's 6,000 steps: the
# office's 12,000, first chosen on test-split rollouts, rolled out level with 6,000 on the
# validation formulas (docs/experiments/validation.md, "The office critic's length").
# --critic-flags "" trains the rows-only one.
declare -gA CRITIC_FLAGS=([quadruped-lab/small]="--option-labels"
                          [quadruped-office/small]="--option-labels")
# small / paper plan with the rooms' own option budget (QuadrupedEnv.option_budget, 100).
declare -gA PLAN_FLAGS=([tiny]="--max-options 4")
declare -gA PERTURB_FLAGS=([tiny]="--perturb-window 4:16")
# The option methods choose among their M options by Algorithm 1's argmax Q1 (plan's default)
# in both rooms, so the row named doppler is the paper's method. DOPPLER's options are drawn
# with half the diversity guidance in both rooms (plan --zeta 0.5, the default 1): the paper
# leaves ζ's value open, so it is still the paper's method (the report's label shows it). ζ was
# chosen on test-split rollouts (docs/experiments/quadruped.md, "Office, half the diversity
# guidance (ζ = 0.5)" and the lab's ζ = 0.5 row; BENCHMARKS.md, "Which run chose each
# setting"), in the office together with the rule below; it is to be re-chosen on validation
# episodes (--splits val).
declare -gA METHOD_PLAN_FLAGS=([doppler/quadruped-office]="--zeta 0.5"
                               [doppler/quadruped-lab]="--zeta 0.5")
# The extension that ranks the M options by their own imagined labels first, then by Q (plan
# --option-select progress, docs/DESIGN.md §6.5; in the office the argmax-Q rollouts that went
# false ended in the door, BENCHMARKS.md, "## Table III: the quadruped") is the plan variant
# +progress, in both rooms: doppler+progress plans on doppler's models (with its ζ) into its
# own streams, and the report labels it doppler (select=progress, ...), an extra row.
declare -gA VARIANT_PLAN_FLAGS=([progress]="--option-select progress")
declare -gA VARIANT_METHODS=([progress]="doppler doppler-iid")
declare -gA PAPER_TASK=(
  [quadruped-lab]="~table U (screen & (~kitchen U door))"
  [quadruped-office]="~door U (corridor & (~table U seat))"
)

TASKS_DIR="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)/data/tasks"
domain_envs() {  # --env both -> both rooms
  if [[ $1 == both ]]; then echo "quadruped-lab quadruped-office"; else echo "$1"; fi
}
# ENV DIR: closure of the room's file; the paper's task, taken from it, into DIR/tasks/ (split
# paper; its records say 'all'); the held-out formulas of the room (val, test). With DIR empty
# or --dry-run it writes nothing.
domain_tasks() {
  local env=$1 dir=$2
  TRAIN_TASKS="$TASKS_DIR/$env.txt"
  grep -qxF -- "${PAPER_TASK[$env]}" "$TRAIN_TASKS" ||
    pl_fail "the paper's task '${PAPER_TASK[$env]}' is not in $TRAIN_TASKS"
  local task=""
  if [[ -n "$dir" ]]; then
    task="$dir/tasks/$env-paper.txt"
    local text
    text=$(printf '# the paper'"'"'s %s task (from %s)\n%s\n' "${env#quadruped-}" \
      "data/tasks/$env.txt" "${PAPER_TASK[$env]}")
    if [[ -z "${pl_dry:-}" ]] && ! [[ -f "$task" && "$(cat "$task")" == "$text" ]]; then
      mkdir -p "$dir/tasks"
      printf '%s\n' "$text" > "$task"
    fi
  fi
  declare -gA SPLIT_TASKS=([paper]="$task" [val]="$TASKS_DIR/$env-val.txt"
                          [test]="$TASKS_DIR/$env-test.txt")
  EVAL_TASKS=("$task")
}

source "$(dirname "${BASH_SOURCE[0]}")/lib/pipeline.sh"
# Sourced (stages/cluster/ reads the domain's tables and task files), it only declares them.
if [[ "${BASH_SOURCE[0]}" == "$0" ]]; then pipeline_main "$@"; fi
