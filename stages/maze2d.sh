#!/usr/bin/env bash
# The Maze2d pipeline of DOPPLER (Table I), end to end, from the subcommands:
#   collect -> label -> closure of the 160 TRAIN tasks -> (per seed) the models the methods
#   need -> plan (train + test tasks, per method) -> rollout (nominal and --perturb) -> report.
#   stages/maze2d.sh --preset small --env maze2d-medium --seeds "0 1 2"
#   stages/maze2d.sh --preset tiny --tasks 3 --starts 1 --out /tmp/smoke      (a minute)
# The stages and flags are stages/lib/pipeline.sh's (shared with pusht.sh and quadruped.sh).
set -euo pipefail

PIPELINE_NAME=maze2d.sh
PIPELINE_DESCRIPTION="The Maze2d pipeline of DOPPLER (Table I): collect -> label -> closure of the
train tasks -> per seed: models -> plan (train + test tasks, per method) -> rollout (nominal,
--perturb) -> report. --splits val plans the validation tasks from validation starts instead."
PIPELINE_ENVS="maze2d-medium maze2d-large"
PIPELINE_DEFAULT_ENV=maze2d-medium
PIPELINE_METHODS_ALL="doppler doppler-iid q-guidance diffuser ltldog-s ltldog-r"

# Preset values, keyed by PRESET or ENV/PRESET (the latter wins); flags override them.
declare -gA COLLECT_STEPS=([tiny]=4000 [small]=1000000 [paper]=2000000)
declare -gA STARTS=([tiny]=1 [small]=10 [paper]=10)
declare -gA METHODS=([tiny]="doppler doppler-iid" [small]="doppler doppler-iid"
                    [paper]="doppler doppler-iid")
# Horizon of RUN/plan.pt, the long-horizon model of diffuser / ltldog-s / ltldog-r: LTLDoG's
# 384 (medium) and 512 (large) at paper scale; 256 at the small preset, which trains on one core.
# Maze2d's stream is continuous across the collector's goal cuts, so its windows cross them
# (--cross-episodes): an episode ends at each goal the collector reaches, far sooner than any
# of these horizons.
declare -gA PLAN_HORIZON=([tiny]=16 [small]=256 [paper]=384 [maze2d-large/paper]=512)
declare -gA PLAN_MODEL_FLAGS=([tiny]="--cross-episodes"
  [small]="--cross-episodes --batch-size 32 --steps 3000"
  [paper]="--cross-episodes --n-diffusion-steps 256 --batch-size 512 --steps 125000")
declare -gA POLICY_HORIZON=([tiny]=16 [small]=16 [paper]=16)
declare -gA DIFFUSION_FLAGS=() ROLLOUT_FLAGS=()
# LTLDoG-R's regressor on Maze2d-medium at the small preset: the reference's regression of the
# continuous satisfaction value (guided by its value, with the early stop), chosen over the
# classifier on the validation episodes (BENCHMARKS.md, "Which run chose each setting"); its
# rows are labelled ltldog-r (regressor=value).
declare -gA REGRESSOR_FLAGS=([maze2d-medium/small]="--target value")
# The Maze2d critic at the small preset, chosen on each maze's validation episodes
# (BENCHMARKS.md, "Which run chose each setting"): 12,000 training steps, twice train-critic's
# default, and --option-labels, the option's region labels beside its rows as the critic's
# input (Algorithm 1 unchanged; the report labels its rows critic_inputs=labels).
# --critic-flags "--steps 12000" trains the rows-only critic of the official code instead.
declare -gA CRITIC_FLAGS=([maze2d-medium/small]="--steps 12000 --option-labels"
                          [maze2d-large/small]="--steps 12000 --option-labels")
# tiny: short episodes (4 options) with the perturbation inside them, so a smoke run is quick.
declare -gA PLAN_FLAGS=([tiny]="--max-options 4")
declare -gA PERTURB_FLAGS=([tiny]="--perturb-window 4:16")
# LTLDoG-S's guidance scale on Maze2d-medium at the small preset: 1, re-derived for our score's
# units and chosen on the validation episodes (BENCHMARKS.md, "Which run chose each setting"),
# instead of the reference's 10; its rows are labelled ltldog-s (scale=1).
declare -gA METHOD_PLAN_FLAGS=([ltldog-s/maze2d-medium/small]="--guide-scale 1")
# The open-loop baselines' one plan is executed until its rows run out (plan's default); the
# variant +hold executes it as the LTLDoG / Diffuser reference scripts do (plan
# --open-loop-steps limit: tracked for the env's episode limit, the last waypoint held at rest
# after the plan's end), on the same models, into its own streams and its own report row
# (open_loop_steps=limit): the row the baselines' published figures were measured under.
declare -gA VARIANT_PLAN_FLAGS=([hold]="--open-loop-steps limit")
declare -gA VARIANT_METHODS=([hold]="diffuser ltldog-s ltldog-r")

TASKS_DIR="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)/data/tasks"
domain_tasks() {  # ENV DIR: the paper's 160 train / 40 test Until formulas; 40 validation
  TRAIN_TASKS="$TASKS_DIR/maze2d-until-train.txt"
  declare -gA SPLIT_TASKS=([train]="$TRAIN_TASKS" [test]="$TASKS_DIR/maze2d-until-test.txt"
                         [val]="$TASKS_DIR/maze2d-until-val.txt")
  EVAL_TASKS=("$TRAIN_TASKS" "${SPLIT_TASKS[test]}")
}

source "$(dirname "${BASH_SOURCE[0]}")/lib/pipeline.sh"
# Sourced (stages/cluster/ reads the domain's tables and task files), it only declares them.
if [[ "${BASH_SOURCE[0]}" == "$0" ]]; then pipeline_main "$@"; fi
