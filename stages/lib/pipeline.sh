# shellcheck shell=bash
# stages/lib/pipeline.sh: the DOPPLER pipeline of one domain, shared by stages/maze2d.sh,
# stages/pusht.sh and stages/quadruped.sh (sourced, not run). Per env of the domain:
#   collect -> label -> closure of the TRAIN tasks -> per seed: the models the requested
#   methods need -> plan (per method) -> rollout (nominal, --perturb, --control-noise) -> report
#
# A wrapper declares its domain, then calls `pipeline_main "$@"`:
#
#   PIPELINE_NAME=maze2d.sh                  name in messages and --help
#   PIPELINE_ENVS="maze2d-medium maze2d-large"   accepted --env values
#   PIPELINE_DEFAULT_ENV=maze2d-medium
#   PIPELINE_METHODS_ALL="doppler doppler-iid ..."   what --methods all means (the methods valid
#                                            for the domain, and the plan variants M+V that are
#                                            its extensions; those whose method the installed
#                                            doppler does not register yet are skipped with a
#                                            warning)
#   PIPELINE_CONTROL_NOISE=1                 (optional) accept --control-noise X
#   PIPELINE_SPLITS="train test val"         (optional) accepted --splits values (this default)
#   PIPELINE_DEFAULT_SPLITS="train test"     (optional) the splits planned without --splits,
#                                            together into one stream (this default)
#   Preset tables, associative arrays (declare -gA: the cluster jobs source the wrapper inside
#   a function) keyed by PRESET or by ENV/PRESET (the latter wins):
#     COLLECT_STEPS STARTS METHODS           defaults of --collect-steps, --starts, --methods
#     PLAN_HORIZON                           horizon of RUN/plan.pt (diffuser, ltldog-s/-r)
#     POLICY_HORIZON                         horizon of RUN/policy.pt (diffusion-policy)
#     DIFFUSION_FLAGS CRITIC_FLAGS REGRESSOR_FLAGS PLAN_FLAGS ROLLOUT_FLAGS PERTURB_FLAGS
#                                            extra flags of those stages (word-split; the
#                                            trained models' come before --diffusion-steps and
#                                            --critic-steps, DIFFUSION_FLAGS' for the option
#                                            model and the policy alike, so a table's --steps is
#                                            a default: pl_role_flags). --option-model-flags
#                                            replaces DIFFUSION_FLAGS for the option model only,
#                                            --critic-flags CRITIC_FLAGS
#     PLAN_MODEL_FLAGS                       train-diffusion flags of RUN/plan.pt (after
#                                            --diffusion-steps, so its own --steps wins)
#   METHOD_PLAN_FLAGS (optional) plan flags of one method, keyed by METHOD/ENV/PRESET,
#                            METHOD/ENV, METHOD/PRESET or METHOD (the first set wins), after
#                            PLAN_FLAGS: e.g. --option-select, which plan refuses for methods
#                            that do not choose among options
#   VARIANT_PLAN_FLAGS (optional) the domain's plan variants: VARIANT's extra plan flags, keyed
#                            by VARIANT/ENV/PRESET, VARIANT/ENV, VARIANT/PRESET or VARIANT (the
#                            first set wins). A method spec M+V (e.g. doppler+progress) plans
#                            with --method M, M's METHOD_PLAN_FLAGS, then V's flags, on M's
#                            models (it trains nothing M does not), into its own streams
#                            plans-M+V[-SPLIT].jsonl, rollout-M+V[-SPLIT][-COND].zarr: another
#                            decision rule beside the method as published, its own report row
#   VARIANT_METHODS (optional) the methods a variant applies to, keyed by VARIANT (default: any
#                            method of the domain)
#   domain_envs ENV          print the env ids that --env ENV stands for (default: ENV)
#   domain_tasks ENV DIR     set TRAIN_TASKS (the closure's task file), EVAL_TASKS (array: the
#                            task files of the default splits, planned together) and
#                            SPLIT_TASKS[SPLIT] (declare -gA: the task file of each split the
#                            domain knows); may write files in DIR. With DIR empty it only
#                            names them (the check of --splits before anything is written):
#                            a file it would write may then be named ''.
#
# Each method needs model roles, which the installed doppler lists (`doppler methods`: each
# role's file in RUN/, the command that trains it, the models that training reads). The
# pipeline trains a role only when a requested method needs it, with the role's preset tables:
#   diffusion  DIFFUSION_FLAGS (at the option horizon of the preset), or --option-model-flags
#   critic     CRITIC_FLAGS, or --critic-flags
#   plan       PLAN_HORIZON, PLAN_MODEL_FLAGS (the long-horizon baselines' model)
#   regressor  REGRESSOR_FLAGS
#   policy     POLICY_HORIZON, DIFFUSION_FLAGS (diffusion-policy)
#
# Layout under --out DIR (one env): DIR/data.zarr, DIR/closure.json, DIR/seed-S/{diffusion.pt,
# critic.pt, plan.pt, regressor.pt, policy.pt, plans-M.jsonl, rollout-M.zarr,
# rollout-M-perturb.zarr, rollout-M-noise.zarr}, DIR/report/, DIR/timings.tsv, DIR/logs/ (each
# stage's stdout: its JSON summary lines). Next to each model the pipeline trained, MODEL.cmd
# (e.g. seed-S/critic.pt.cmd): the command that trained it, one shell-quoted line (pl_record). Several envs (quadruped --env both): the same per env
# in DIR/ENV/, one report over all of them in DIR/report/, one DIR/timings.tsv.
#
# Splits (--splits): the domain's default splits (maze2d, pusht: train + test; the quadruped:
# the paper's formula of the room) are planned together into plans-M.jsonl as above. Any other
# split, or a default split asked for without the rest of them, has streams of its own:
# plans-M-SPLIT.jsonl, rollout-M-SPLIT.zarr, rollout-M-SPLIT-perturb.zarr, ... on the same
# models. Validation starts (split val) come from plan --starts-seed PL_VAL_STARTS_SEED, every
# other split's from plan's default, PL_TEST_STARTS_SEED, so no test start is ever used to
# choose a setting.
#
# Reruns skip every stage whose output exists and is not older than its inputs (make's rule,
# file times: a plan stream's are the models its method plans with, a rollout's its plan
# stream, a model's the models its training reads; done_already), redo the others (training and
# rollouts resume from their saved state with --resume, unless that state is older than an
# input); --force reruns all of them. A model is skipped only when its MODEL.cmd
# is the command the run would train it with now: a model trained with other flags stops the
# run before any stage (exit 2, one line; the model is kept), and a model without MODEL.cmd
# (made before the pipeline recorded them) is kept with a warning that its flags cannot be
# checked. A failing stage stops the run (exit 1); bad flags exit 2.

set -euo pipefail

PIPELINE_ROOT=$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)

# The seeds of the start states (plan --starts-seed): the test starts are plan's default (not
# passed, so the commands of the default splits are those of earlier runs); validation starts
# are another, fixed seed.
PL_TEST_STARTS_SEED=0
PL_VAL_STARTS_SEED=1

pl_usage_error() { echo "${PIPELINE_NAME}: $* (try --help)" >&2; exit 2; }
pl_fail() { echo "${PIPELINE_NAME}: error: $*" >&2; exit 1; }
pl_is_uint() { [[ $1 =~ ^[0-9]+$ ]]; }

pipeline_usage() {
  local noise="" variants
  variants=$(pl_variant_help)
  [[ -n "${PIPELINE_CONTROL_NOISE:-}" ]] && noise="
  --control-noise X           also roll out every method with Gaussian actuation noise of std X
                              (env units) into rollout-M-noise.zarr (report condition 'noise X')"
  cat <<EOF
${PIPELINE_DESCRIPTION:-}
Usage: stages/${PIPELINE_NAME} [FLAGS]

Flags (each overrides the preset's value):
  --preset tiny|small|paper   sizes of data, models and evaluation (default small)
  --out DIR                   output folder (default runs/ENV-PRESET); everything goes under it
  --env ENV                   ${PIPELINE_ENVS// /|} (default ${PIPELINE_DEFAULT_ENV})
  --seeds "0 1 2"             model seeds: the models are trained, planned and rolled out once
                              per seed; the report gives mean ± std over seeds (default 0)
  --starts N                  seeded start states per task
  --tasks N                   only the first N tasks of each task file (a quick subset)
  --splits "S ..."            task splits planned and rolled out: ${PIPELINE_SPLITS:-train test val}
                              (default '${PIPELINE_DEFAULT_SPLITS:-train test}'); val plans the
                              validation tasks from other starts (--starts-seed
                              ${PL_VAL_STARTS_SEED}) into plans-M-val.jsonl, rollout-M-val*.zarr
  --methods "M ..."           planning methods, or 'all' (${PIPELINE_METHODS_ALL}); each
                              method's models are trained only when it is asked for. M+V:
                              method M with plan variant V's extra flags, on M's models (no
                              training of its own), into plans-M+V.jsonl, rollout-M+V*.zarr,
                              its own report row${variants}
  --collect-steps N           steps of non-expert data to collect
  --diffusion-steps N         training steps of the diffusion models (options, plan, policy)
  --critic-steps N            training steps of the option critic
  --critic-flags "FLAGS"      train-critic's flags instead of the domain's preset table
                              (CRITIC_FLAGS), e.g. "--steps 12000" for a critic that reads an
                              option's rows only where the table adds --option-labels;
                              --critic-steps comes after them, so its --steps wins
  --option-model-flags "FLAGS"
                              train-diffusion's flags of the option model (diffusion.pt)
                              instead of the domain's preset table (DIFFUSION_FLAGS; the
                              policy and the long-horizon plan model keep theirs), e.g.
                              "--inpaint position" for options conditioned on the start
                              position only; --diffusion-steps comes after them, so its
                              --steps wins
  --lr-schedule constant|cosine
                              learning-rate schedule of the diffusion models and the critic
                              (default: the trainers' constant); cosine decays the rate to 0
                              over the steps, for runs shortened with --diffusion-steps and
                              --critic-steps
  --video N                   mp4 of the first N episodes of each rollout (default 2)
  --jobs N                    rollouts run in parallel (default 2, one thread each)
  --threads N                 torch threads of the training stages (default 1: on a shared
                              2-core machine one thread trained 7x faster than two)
  --no-perturb                skip the kidnapped-robot rollouts (rollout --perturb)${noise}
  --force                     rerun every stage, overwriting the outputs of an earlier run
  --data-only                 stop after the dataset and the closure (before any model)
  --no-report                 skip the report (e.g. when the caller reports elsewhere)
  --results-list FILE         write the run's rollout results, one path a line, to FILE (the
                              inputs its report reads; also with --dry-run)
  --dry-run                   print the stage commands (shell-quoted, one a line, on stdout)
                              instead of running them; nothing is written but --results-list
  -h, --help                  this help

Preset defaults (tiny / small / paper):
$(pl_preset_table)
A rerun skips the stages whose outputs exist (redoing one older than a model or plan it was
made from) and resumes interrupted training and rollouts;
a model trained with other flags than this run's (its MODEL.cmd) stops it: --force retrains.
Stage times go to DIR/timings.tsv, each stage's stdout to DIR/logs/.
EOF
}

# pl_lookup TABLE KEY...: the first of TABLE[KEY] that is set (empty when none is).
pl_lookup() {
  [[ "$(declare -p "$1" 2>/dev/null)" == "declare -A"* ]] || return 0  # no such table
  local -n _table=$1; shift
  local k
  for k in "$@"; do
    if [[ -v "_table[$k]" ]]; then printf '%s' "${_table[$k]}"; return 0; fi
  done
  return 0
}
# pl_value TABLE: TABLE's value for the current env and preset.
pl_value() { pl_lookup "$1" "$cur_env/$preset" "$preset"; }
# pl_role_flags ROLE DIFFUSION_STEPS CRITIC_STEPS: set PL_FLAGS to ROLE's preset-table flags and
# --steps (from the given step counts; empty: none) in the order the tables document: the
# DIFFUSION_FLAGS models' (the option model and Diffusion Policy's policy, which share that
# table), the critic's and the regressor's table first, so a table's --steps is a default the
# step counts override; the long-horizon plan model's after them, so PLAN_MODEL_FLAGS'
# schedule wins. The option model's table is replaced by option_model_flags and the critic's
# by critic_flags when set (--option-model-flags, --critic-flags; set but empty: no flags),
# still before the step counts. The local pipeline and the cluster's train job both build
# their commands with it.
pl_role_flags() {
  local role=$1 steps=() table extra
  case "$role" in
    diffusion) table=DIFFUSION_FLAGS ;;
    critic) table=CRITIC_FLAGS ;;
    plan) table=PLAN_MODEL_FLAGS ;;
    policy) table=DIFFUSION_FLAGS ;;
    regressor) table=REGRESSOR_FLAGS ;;
    *) PL_FLAGS=(); return 0 ;;  # a role without a table
  esac
  if [[ $role == critic ]]; then
    [[ -z "$3" ]] || steps=(--steps "$3")
  elif [[ $role != regressor ]]; then
    [[ -z "$2" ]] || steps=(--steps "$2")
  fi
  # The regressor has no schedule flag; every other trainer takes --lr-schedule.
  [[ -z "${lr_schedule:-}" || $role == regressor ]] || steps+=(--lr-schedule "$lr_schedule")
  if [[ $role == critic && -n "${critic_flags+set}" ]]; then
    read -ra extra <<< "$critic_flags"
  elif [[ $role == diffusion && -n "${option_model_flags+set}" ]]; then
    read -ra extra <<< "$option_model_flags"
  else
    read -ra extra <<< "$(pl_value "$table")"
  fi
  case "$role" in
    plan) PL_FLAGS=("${steps[@]}" "${extra[@]}") ;;
    *) PL_FLAGS=("${extra[@]}" "${steps[@]}") ;;
  esac
}
# pl_method SPEC: the method (plan --method) of a method spec: M of M and of M+V.
pl_method() { printf '%s' "${1%%+*}"; }
# pl_variant_flags VARIANT: VARIANT_PLAN_FLAGS of VARIANT in the current env and preset.
pl_variant_flags() {
  pl_lookup VARIANT_PLAN_FLAGS "$1/$cur_env/$preset" "$1/$cur_env" "$1/$preset" "$1"
}
# pl_plan_flags SPEC: PLAN_FLAGS, then METHOD_PLAN_FLAGS of SPEC's method in the current env and
# preset (keys METHOD/ENV/PRESET, METHOD/ENV, METHOD/PRESET, METHOD), then, for M+V, V's
# VARIANT_PLAN_FLAGS (word-split by the caller).
pl_plan_flags() {
  local m=${1%%+*}
  printf '%s %s' "$(pl_value PLAN_FLAGS)" "$(pl_lookup METHOD_PLAN_FLAGS "$m/$cur_env/$preset" \
    "$m/$cur_env" "$m/$preset" "$m")"
  [[ $1 != *+* ]] || printf ' %s' "$(pl_variant_flags "${1#*+}")"
}
# pl_variants: the domain's plan variants (the names VARIANT_PLAN_FLAGS is keyed by), sorted.
pl_variants() {
  [[ "$(declare -p VARIANT_PLAN_FLAGS 2>/dev/null)" == "declare -A"* ]] || return 0
  local k
  for k in "${!VARIANT_PLAN_FLAGS[@]}"; do echo "${k%%/*}"; done | sort -u | tr '\n' ' ' |
    sed 's/ $//'
}
# pl_variant_help: --help's lines on the domain's variants (none: nothing).
pl_variant_help() {
  local v flags
  for v in $(pl_variants); do
    flags=$(pl_lookup VARIANT_PLAN_FLAGS "$v")
    printf '\n                              M+%s: M with %s' "$v" \
      "${flags:-its flags of the env and preset}"
    if [[ -n "$(pl_lookup VARIANT_METHODS "$v")" ]]; then
      printf ' (M: %s)' "$(pl_lookup VARIANT_METHODS "$v")"
    fi
  done
}

pl_preset_table() {
  local t p row
  for t in COLLECT_STEPS STARTS METHODS PLAN_HORIZON POLICY_HORIZON; do
    declare -p "$t" >/dev/null 2>&1 || continue
    row=""
    for p in tiny small paper; do row+="$(pl_lookup "$t" "$p") / "; done
    printf '  %-16s %s\n' "$t" "${row% / }"
  done
}

pl_parse_flags() {
  preset=small env="$PIPELINE_DEFAULT_ENV" seeds="0" out="" starts="" tasks="" methods=""
  collect_steps="" diffusion_steps="" critic_steps="" video=2 jobs=2 threads=1 perturb=1
  lr_schedule="" force="" control_noise="" splits="${PIPELINE_DEFAULT_SPLITS:-train test}"
  pl_dry="" pl_report=1 pl_results_list="" pl_data_only=0
  unset critic_flags option_model_flags
  while [[ $# -gt 0 ]]; do
    case "$1" in
      -h|--help) pipeline_usage; exit 0 ;;
      --no-perturb) perturb=0; shift; continue ;;
      --force) force=--force; shift; continue ;;
      --dry-run) pl_dry=1; shift; continue ;;
      --no-report) pl_report=0; shift; continue ;;
      --data-only) pl_data_only=1; shift; continue ;;
    esac
    local flag=$1
    case "$flag" in
      --preset|--out|--env|--seeds|--starts|--tasks|--methods|--collect-steps|\
      --diffusion-steps|--critic-steps|--critic-flags|--option-model-flags|--lr-schedule|\
      --video|--jobs|--threads|--splits|--results-list) ;;
      --control-noise) [[ -n "${PIPELINE_CONTROL_NOISE:-}" ]] ||
        pl_usage_error "--control-noise is not a flag of ${PIPELINE_NAME}" ;;
      *) pl_usage_error "unknown argument '$flag'" ;;
    esac
    [[ $# -ge 2 ]] || pl_usage_error "$flag needs a value"
    local value=$2; shift 2
    case "$flag" in
      --preset) preset=$value ;;
      --out) out=$value ;;
      --env) env=$value ;;
      --seeds) seeds=$value ;;
      --starts) starts=$value ;;
      --tasks) tasks=$value ;;
      --methods) methods=$value ;;
      --collect-steps) collect_steps=$value ;;
      --diffusion-steps) diffusion_steps=$value ;;
      --critic-steps) critic_steps=$value ;;
      --critic-flags) critic_flags=$value ;;
      --option-model-flags) option_model_flags=$value ;;
      --lr-schedule) lr_schedule=$value ;;
      --video) video=$value ;;
      --jobs) jobs=$value ;;
      --threads) threads=$value ;;
      --control-noise) control_noise=$value ;;
      --splits) splits=$value ;;
      --results-list) pl_results_list=$value ;;
    esac
  done
  case "$preset" in tiny|small|paper) ;; *)
    pl_usage_error "--preset must be tiny, small or paper, got '$preset'" ;;
  esac
  [[ " $PIPELINE_ENVS " == *" $env "* ]] ||
    pl_usage_error "--env must be one of: ${PIPELINE_ENVS// /, } (got '$env')"
  local name
  for name in starts tasks collect_steps diffusion_steps critic_steps; do
    local v=${!name}
    [[ -z "$v" ]] || { pl_is_uint "$v" && (( v >= 1 )); } ||
      pl_usage_error "--${name//_/-} must be a positive integer, got '$v'"
  done
  case "$lr_schedule" in ""|constant|cosine) ;; *)
    pl_usage_error "--lr-schedule must be constant or cosine, got '$lr_schedule'" ;;
  esac
  pl_is_uint "$video" || pl_usage_error "--video must be an integer >= 0, got '$video'"
  for name in jobs threads; do
    { pl_is_uint "${!name}" && (( ${!name} >= 1 )); } ||
      pl_usage_error "--$name must be a positive integer, got '${!name}'"
  done
  [[ -n "${seeds// /}" ]] || pl_usage_error "--seeds must name at least one seed"
  local s
  for s in $seeds; do
    [[ $s =~ ^-?[0-9]+$ ]] || pl_usage_error "--seeds must be integers, got '$s'"
  done
  [[ -n "${splits// /}" ]] || pl_usage_error "--splits must name at least one split"
  local sp seen=" "
  for sp in $splits; do
    [[ " ${PIPELINE_SPLITS:-train test val} " == *" $sp "* ]] ||
      pl_usage_error "--splits must be among: ${PIPELINE_SPLITS:-train test val} (got '$sp')"
    [[ "$seen" != *" $sp "* ]] || pl_usage_error "--splits names '$sp' twice"
    seen+="$sp "
  done
  [[ -z "$control_noise" || $control_noise =~ ^[0-9]*\.?[0-9]+([eE][-+]?[0-9]+)?$ ]] ||
    pl_usage_error "--control-noise must be a number >= 0, got '$control_noise'"
}

# pl_query_registry: what the installed doppler registers (`doppler methods --shell`):
# REGISTERED (its methods), METHOD_TRAINS[method] (the roles whose models a pipeline trains for
# it), PL_ROLES (every role, in training order) and, per role, ROLE_FILE (its file in RUN/),
# ROLE_COMMAND (the command that trains it; '-': none), ROLE_NEEDS (the roles whose models
# that training reads, as --ROLE RUN/FILE), ROLE_CLOSURE (yes: it reads --closure) and
# ROLE_DDP (yes: it trains under torchrun).
pl_query_registry() {
  local lines kind name rest
  lines=$("$DOPPLER" methods --shell) || pl_fail "'$DOPPLER methods --shell' failed"
  declare -gA METHOD_TRAINS=() ROLE_FILE=() ROLE_COMMAND=() ROLE_NEEDS=() ROLE_CLOSURE=() \
    ROLE_DDP=()
  REGISTERED="" PL_ROLES=""
  while read -r kind name rest; do
    case "$kind" in
      method) REGISTERED+=" $name" METHOD_TRAINS[$name]=$rest ;;
      role) PL_ROLES+=" $name"
        read -r "ROLE_FILE[$name]" "ROLE_COMMAND[$name]" "ROLE_CLOSURE[$name]" \
          "ROLE_DDP[$name]" "ROLE_NEEDS[$name]" <<< "$rest" ;;
    esac
  done <<< "$lines"
  REGISTERED=${REGISTERED# } PL_ROLES=${PL_ROLES# }
}

# Resolve --methods (default, 'all', or a list) against the domain and the registry.
pl_resolve_methods() {
  local requested=$1 m resolved="" skipped=""
  if [[ "$requested" == all ]]; then
    for m in $PIPELINE_METHODS_ALL; do
      if [[ " $REGISTERED " == *" ${m%%+*} "* ]]; then resolved+=" $m"; else skipped+=" $m"; fi
    done
    [[ -z "$skipped" ]] || echo "${PIPELINE_NAME}: warning: --methods all: not registered" \
      "by this doppler yet, skipped:$skipped" >&2
  else
    local base
    for m in $requested; do
      base=${m%%+*}
      [[ " $PIPELINE_METHODS_ALL " == *" $base "* ]] ||
        pl_usage_error "--methods: '$base' is not a method of this domain (${PIPELINE_METHODS_ALL})"
      [[ " $REGISTERED " == *" $base "* ]] ||
        pl_usage_error "--methods: '$base' is not registered by this doppler (it has: $REGISTERED)"
      [[ $m != *+* ]] || pl_check_variant "$m"
      [[ " $resolved " == *" $m "* ]] || resolved+=" $m"
    done
  fi
  resolved=${resolved# }
  [[ -n "$resolved" ]] || pl_usage_error "--methods: no method to run"
  methods=$resolved
}

# pl_check_variant M+V: V is one of the domain's variants (exactly one) and applies to M; else
# exit 2, one line.
pl_check_variant() {
  local m=${1%%+*} v=${1#*+} known applies
  known=$(pl_variants)
  [[ -n "$v" && " $known " == *" $v "* ]] ||
    pl_usage_error "--methods: '$1': '$v' is not a plan variant of ${PIPELINE_NAME}" \
      "(variants: ${known:-none}; a spec is METHOD or METHOD+VARIANT)"
  applies=$(pl_lookup VARIANT_METHODS "$v")
  [[ -z "$applies" || " $applies " == *" $m "* ]] ||
    pl_usage_error "--methods: '$1': variant '$v' applies to $applies only"
}

# pl_check_variants ENVS: every variant among the methods has plan flags in each env (a variant
# without them would plan its method's stream again under another name; exit 2, one line).
pl_check_variants() {
  local e m
  for e in $1; do
    cur_env=$e
    for m in $methods; do
      [[ $m != *+* || -n "$(pl_variant_flags "${m#*+}")" ]] ||
        pl_usage_error "--methods: '$m': variant '${m#*+}' has no plan flags for $e at preset" \
          "$preset"
    done
  done
}

# pl_needed_roles: NEEDED, the models the methods need (with those their training reads), in
# training order.
pl_needed_roles() {
  local r m
  NEEDED=""
  for r in $PL_ROLES; do
    for m in $methods; do
      [[ " ${METHOD_TRAINS[${m%%+*}]} " == *" $r "* ]] || continue
      [[ ${ROLE_COMMAND[$r]} != - ]] ||
        pl_fail "method ${m%%+*} needs a '$r' model, which this pipeline cannot train"
      NEEDED+=" $r"
      break
    done
  done
  NEEDED=${NEEDED# }
}

# pl_train_command ROLE RUN: set PL_CMD to the training of ROLE's model into RUN (the words
# after the doppler command; the run's flags follow them): COMMAND DATASET, the models it reads
# (--NEED RUN/FILE), --closure CLOSURE, -o RUN/FILE and, for the long-horizon plan model and
# the policy, --horizon from PLAN_HORIZON / POLICY_HORIZON. The local pipeline and the
# cluster's train job both build their commands with it.
pl_train_command() {
  local role=$1 run=$2 need table="" h
  PL_CMD=("${ROLE_COMMAND[$role]}" "$data")
  for need in ${ROLE_NEEDS[$role]}; do PL_CMD+=("--$need" "$run/${ROLE_FILE[$need]}"); done
  if [[ ${ROLE_CLOSURE[$role]} == yes ]]; then PL_CMD+=(--closure "$closure"); fi
  PL_CMD+=(-o "$run/${ROLE_FILE[$role]}")
  case "$role" in plan) table=PLAN_HORIZON ;; policy) table=POLICY_HORIZON ;; esac
  if [[ -n "$table" ]]; then
    h=$(pl_value "$table")
    [[ -n "$h" ]] || pl_fail "$table has no value for $cur_env at preset $preset"
    PL_CMD+=(--horizon "$h")
  fi
}

# -- the record of a model's training -----------------------------------------------------------
# pl_record BASE SEED: set PL_RECORD to the record of the training pl_train_command and
# pl_role_flags built (PL_CMD, PL_FLAGS): the words after the doppler command that say what is
# trained, COMMAND DATASET ... --preset PRESET --seed SEED FLAGS, shell-quoted on one line.
# Left out are the words that say how it runs, not what it trains (--threads, --device,
# --resume, --force, the launcher), and BASE/ (the env's folder) from the paths under it, so a
# run folder that moved keeps its records. The local pipeline and the cluster's train job
# record the same line for the same model.
pl_record() {
  local base=$1 w words=("${PL_CMD[@]}" --preset "$preset" --seed "$2" "${PL_FLAGS[@]}")
  PL_RECORD=""
  for w in "${words[@]}"; do
    [[ $w != "$base"/* ]] || w=${w#"$base"/}
    PL_RECORD+="$(printf '%q' "$w") "
  done
  PL_RECORD=${PL_RECORD% }
}

# pl_check_model MODEL: MODEL may be skipped with PL_RECORD (pl_record) as its training: there
# is no MODEL (it will be trained), or MODEL.cmd is PL_RECORD; a MODEL without MODEL.cmd warns
# (one line) and is kept. A MODEL.cmd that differs: exit 2 with one line naming the model and
# the words that differ (PL_RETRAIN_HINT: how to go on; default the stage scripts' --force;
# the cluster's, which has no --force, is PL_CLUSTER_RETRAIN_HINT).
PL_CLUSTER_RETRAIN_HINT="remove it and its .cmd to retrain, or submit with another --out"
pl_check_model() {
  local model=$1 recorded
  [[ -e "$model" ]] || return 0
  if [[ ! -f "$model.cmd" ]]; then
    echo "${PIPELINE_NAME}: warning: ${model#"$PWD"/} has no ${model##*/}.cmd (made before" \
      "the pipeline recorded its training command): kept, its flags cannot be checked" >&2
    return 0
  fi
  recorded=$(< "$model.cmd")
  [[ "$recorded" != "$PL_RECORD" ]] || return 0
  local was now p=0 s=0
  read -ra was <<< "$recorded"
  read -ra now <<< "$PL_RECORD"
  while (( p < ${#was[@]} && p < ${#now[@]} )) && [[ ${was[p]} == "${now[p]}" ]]; do
    p=$((p + 1))
  done
  # a differing value is shown with its flag (--steps 3, not 3)
  (( p == 0 )) || [[ ${was[p]:-${now[p]:-}} == -* || ${was[p - 1]} != -* ]] || p=$((p - 1))
  while (( s < ${#was[@]} - p && s < ${#now[@]} - p )) &&
        [[ ${was[-1 - s]} == "${now[-1 - s]}" ]]; do
    s=$((s + 1))
  done
  was=("${was[@]:p:${#was[@]}-p-s}") now=("${now[@]:p:${#now[@]}-p-s}")
  local then_words="'${was[*]}'" now_words="'${now[*]}'"
  (( ${#was[@]} )) || then_words=nothing
  (( ${#now[@]} )) || now_words=nothing
  echo "${PIPELINE_NAME}: error: ${model#"$PWD"/} was trained by a different command" \
    "(recorded in ${model##*/}.cmd: $then_words where this run has $now_words);" \
    "${PL_RETRAIN_HINT:-rerun with --force to retrain, or use another --out}" >&2
  exit 2
}

# pl_write_record MODEL: PL_RECORD into MODEL.cmd (through a temporary file renamed into
# place), once MODEL's training has succeeded.
pl_write_record() {
  printf '%s\n' "$PL_RECORD" > "$1.cmd.tmp.$$"
  mv -f "$1.cmd.tmp.$$" "$1.cmd"
}

# pl_check_models DIR DATA: pl_check_model for every model the run trains into DIR/seed-S/
# (NEEDED x --seeds, dataset DATA, closure DIR/closure.json) in the current env; nothing with
# --force, which retrains them all. The check before any stage, so that a rerun with other
# training flags stops before anything is half done.
pl_check_models() {
  [[ -z "$force" ]] || return 0
  local dir=$1 seed role
  data=$2 closure="$1/closure.json"
  for seed in $seeds; do
    for role in $NEEDED; do
      pl_role_flags "$role" "$diffusion_steps" "$critic_steps"
      pl_train_command "$role" "$dir/seed-$seed"
      pl_record "$dir" "$seed"
      pl_check_model "$dir/seed-$seed/${ROLE_FILE[$role]}"
    done
  done
}

# -- running stages -------------------------------------------------------------------------------
# pl_slug NAME: a file name for a stage ("train-critic seed 0" -> train-critic-seed-0).
pl_slug() { local s=${1//[^A-Za-z0-9._-]/-}; echo "${s//--/-}"; }

# stage NAME CMD...: run CMD (stdout to DIR/logs/NAME.out), time it into timings.tsv; with
# --dry-run, print CMD (shell-quoted, one line on stdout) instead.
stage() {
  local name=$1; shift
  if [[ -n "$pl_dry" ]]; then printf '%q' "$1"; shift; printf ' %q' "$@"; echo; return 0; fi
  local t0=$SECONDS rc=0 log
  log="$logs/$(pl_slug "$name").out"
  echo "== $name" >&2
  "$@" > "$log" || rc=$?
  if (( rc != 0 )); then
    echo "${PIPELINE_NAME}: error: stage '$name' failed (exit $rc); its stdout: $log" >&2
    exit "$rc"
  fi
  printf '%s\t%s\n' "$name" "$((SECONDS - t0))" >> "$timings"
  echo "   $name: $((SECONDS - t0)) s" >&2
}

# pl_newer INPUT FILE: true when INPUT is newer than FILE (modification times): its target
# (bash -nt, which follows links) or, when INPUT is a symbolic link, the link itself (find
# -newer without -L): a model path re-pointed at an older file is a change all the same, and
# what was made from the old target is out of date. FILE is an output a stage writes (not a
# link).
pl_newer() {
  [[ $1 -nt $2 ]] && return 0
  [[ -L $1 && -n $(find -P "$1" -maxdepth 0 -newer "$2" 2>/dev/null) ]]
}

# done_already FILE [INPUT...]: true (skip the stage) when FILE exists, --force was not given
# and FILE is up to date, make's rule: no INPUT (a file FILE was made from) is newer than FILE
# (pl_newer: modification times, a link's own or its target's) or remade by this run
# (PL_REMADE: a dry run writes nothing, and a coarse clock can give a remade input FILE's own
# time). An out-of-date FILE is redone,
# with one stderr line naming the input and PL_REPLACE=--force (the stage replaces FILE through
# its own atomic write); else PL_REPLACE is the run's --force or nothing. A stage that is not
# skipped marks FILE remade, for the stages made from it.
declare -gA PL_REMADE=()
done_already() {
  local f=$1 input
  shift
  PL_REPLACE=$force
  if [[ -z "$force" && -e "$f" ]]; then
    for input in "$@"; do
      if [[ -n "${PL_REMADE[$input]:-}" ]]; then
        echo "-- redo: ${f#"$out"/}: this run remakes ${input#"$out"/}" >&2
      elif pl_newer "$input" "$f"; then
        echo "-- redo: ${f#"$out"/} is older than ${input#"$out"/}" >&2
      else
        continue
      fi
      PL_REPLACE=--force
      break
    done
    if [[ -z "$PL_REPLACE" ]]; then
      echo "-- skip: ${f#"$out"/} exists" >&2
      return 0
    fi
  fi
  PL_REMADE[$f]=1
  stages_run=$((stages_run + 1))
  return 1
}

# pl_resume_flags STATE INPUT...: PL_RUN_FLAGS, the flags of a resumable stage that
# done_already did not skip: --resume (continue from STATE, the training state or the finished
# rollout chunks an interrupted run left), unless that would continue work made from an older
# input: --force without --resume (a run from scratch, replacing the output and STATE) with
# the run's --force and when STATE is older than an INPUT or one this run remade (one stderr
# line). An out-of-date output being redone (PL_REPLACE) gets --force, and --resume beside it
# when a STATE newer than every input is there: an interrupted redo continues (the old output
# stays until its replacement is written, so it is still out of date on the next rerun).
pl_resume_flags() {
  local state=$1 input
  shift
  PL_RUN_FLAGS=(--force)
  [[ -z "$force" ]] || return 0
  if [[ -e "$state" ]]; then
    for input in "$@"; do
      if [[ -n "${PL_REMADE[$input]:-}" ]] || pl_newer "$input" "$state"; then
        echo "-- redo: ${state#"$out"/} (an unfinished run) is older than" \
          "${input#"$out"/}: not resumed" >&2
        return 0
      fi
    done
  fi
  PL_RUN_FLAGS=(--resume)
  if [[ -n "$PL_REPLACE" ]]; then
    PL_RUN_FLAGS=(--force)
    [[ ! -e "$state" ]] || PL_RUN_FLAGS=(--force --resume)
  fi
}

# pl_rollout OUT NAME FLAGS...: the rollout of the caller's plan stream ($plans, the command
# $rollout) with FLAGS into OUT, in the background, unless OUT is up to date; OUT joins the
# caller's results. Its resume state, the finished chunks, is the sibling folder .NAME.partial.
pl_rollout() {
  local r=$1 name=$2
  shift 2
  done_already "$r" "$plans" || { pl_resume_flags "${r%/*}/.${r##*/}.partial" "$plans"
    bg "$name" "${rollout[@]}" "${PL_RUN_FLAGS[@]}" "$@" -o "$r"; }
  results+=("$r")
}

# bg NAME CMD...: a stage in the background, at most --jobs at a time.
running=0
bg() {
  if [[ -n "$pl_dry" ]]; then stage "$@"; return 0; fi
  if (( running >= jobs )); then wait -n; running=$((running - 1)); fi
  stage "$@" &
  running=$((running + 1))
}
wait_all() { while (( running > 0 )); do wait -n; running=$((running - 1)); done; }

# On exit or a signal: end the background stages this script started (their doppler
# processes first, by parent id, then the stage subshells).
pl_cleanup() {
  local pid child
  for pid in $(jobs -pr); do
    for child in $(ps -o pid= --ppid "$pid" 2>/dev/null); do kill "$child" 2>/dev/null || true; done
    kill "$pid" 2>/dev/null || true
  done
}

# -- the pipeline -----------------------------------------------------------------------------
# pl_train_role ROLE RUN SEED: train the model of ROLE into RUN (skipped when there and not
# older than its inputs).
# Its inputs are the models its training reads (ROLE_NEEDS: the critic's option model); the
# dataset and the closure are left out: they are deterministic, and one recollected (deleted to
# save space) is the same bytes, which need no retraining. Its resume state is MODEL.train.pt.
pl_train_role() {
  local role=$1 run=$2 seed=$3 need model inputs=()
  pl_role_flags "$role" "$diffusion_steps" "$critic_steps"
  pl_train_command "$role" "$run"
  model="$run/${ROLE_FILE[$role]}"
  for need in ${ROLE_NEEDS[$role]}; do inputs+=("$run/${ROLE_FILE[$need]}"); done
  done_already "$model" "${inputs[@]}" && return 0
  pl_resume_flags "${model%.pt}.train.pt" "${inputs[@]}"
  stage "${prefix}train-$role seed $seed" "$DOPPLER" "${PL_CMD[@]}" --preset "$preset" \
    --threads "$threads" --seed "$seed" "${PL_FLAGS[@]}" "${PL_RUN_FLAGS[@]}"
  [[ -n "$pl_dry" ]] && return 0
  pl_record "${run%/*}" "$seed"
  pl_write_record "$run/${ROLE_FILE[$role]}"
}

# pl_domain_tasks ENV DIR: domain_tasks ENV DIR, with SPLIT_TASKS reset first.
pl_domain_tasks() {
  TRAIN_TASKS="" EVAL_TASKS=()
  declare -gA SPLIT_TASKS=()
  domain_tasks "$1" "$2"
}

# pl_streams: the plan streams of the env's --splits: STREAM_TAGS (the file-name suffix: '' for
# the default splits planned together, else -SPLIT), STREAM_STARTS_SEEDS ('' for plan's
# default) and STREAM_FILES (the task files, one a line).
pl_streams() {
  local defaults=${PIPELINE_DEFAULT_SPLITS:-train test} together=1 sp
  STREAM_TAGS=() STREAM_STARTS_SEEDS=() STREAM_FILES=()
  for sp in $defaults; do [[ " $splits " == *" $sp "* ]] || together=0; done
  if (( together )); then
    STREAM_TAGS+=("") STREAM_STARTS_SEEDS+=("")
    STREAM_FILES+=("$(printf '%s\n' "${EVAL_TASKS[@]}")")
  fi
  for sp in $splits; do
    (( together )) && [[ " $defaults " == *" $sp "* ]] && continue
    [[ -v "SPLIT_TASKS[$sp]" ]] ||
      pl_usage_error "--splits: ${PIPELINE_NAME} has no task file of split '$sp' for $cur_env"
    STREAM_TAGS+=("-$sp") STREAM_FILES+=("${SPLIT_TASKS[$sp]}")
    if [[ $sp == val ]]; then STREAM_STARTS_SEEDS+=("$PL_VAL_STARTS_SEED")
    else STREAM_STARTS_SEEDS+=(""); fi
  done
}

# pl_check_splits ENVS: every shipped task file the requested splits plan exists (exit 2, one
# line naming it, before anything is written).
pl_check_splits() {
  local e i f
  for e in $1; do
    cur_env=$e
    pl_domain_tasks "$e" ""
    pl_streams
    for i in "${!STREAM_TAGS[@]}"; do
      while IFS= read -r f; do
        [[ -z "$f" || -f "$f" ]] || pl_usage_error "--splits ${splits// /,}: no task file $f"
      done <<< "${STREAM_FILES[$i]}"
    done
  done
}

# pl_env_dir ENV N: ENV's folder of a run over N envs: --out itself for one env, --out/ENV for
# several (the quadruped's rooms).
pl_env_dir() { if (( $2 > 1 )); then echo "$out/$1"; else echo "$out"; fi; }

# pl_env_pipeline ENV DIR: data, closure, models, plans and rollouts of one env.
pl_env_pipeline() {
  cur_env=$1
  local dir=$2
  [[ -n "$pl_dry" ]] || mkdir -p "$dir"
  pl_domain_tasks "$cur_env" "$dir"
  [[ -n "$TRAIN_TASKS" && ${#EVAL_TASKS[@]} -gt 0 ]] ||
    pl_fail "domain_tasks gave no task files for $cur_env"
  pl_streams
  local f g i
  for f in "$TRAIN_TASKS" "${EVAL_TASKS[@]}" "${STREAM_FILES[@]}"; do
    while IFS= read -r g; do
      # with --dry-run a file the domain writes into DIR (the quadruped's paper task) is not there
      [[ -f "$g" || ( -n "$pl_dry" && "$g" == "$dir"/* ) ]] || pl_fail "no task file $g"
    done <<< "$f"
  done

  local n_collect n_starts
  n_collect=${collect_steps:-$(pl_value COLLECT_STEPS)}
  n_starts=${starts:-$(pl_value STARTS)}
  data="$dir/data.zarr"
  # A dataset without data/labels is one whose label stage did not finish.
  if ! done_already "$data/data/labels"; then
    stage "${prefix}collect" "$DOPPLER" collect --env "$cur_env" --steps "$n_collect" --seed 0 \
      -o "$data" --force
    stage "${prefix}label" "$DOPPLER" label "$data"
  fi
  closure="$dir/closure.json"
  done_already "$closure" || stage "${prefix}closure" "$DOPPLER" closure "$TRAIN_TASKS" \
    --env "$cur_env" -o "$closure" $force
  (( ! pl_data_only )) || return 0

  local ltl=() subset=() plan_extra=() rollout_extra perturb_extra starts_flag=() models=()
  [[ -n "$tasks" ]] && subset=(--tasks "$tasks")
  read -ra rollout_extra <<< "$(pl_value ROLLOUT_FLAGS)"
  read -ra perturb_extra <<< "$(pl_value PERTURB_FLAGS)"
  local seed run role method plans r t0
  for seed in $seeds; do
    run="$dir/seed-$seed"
    [[ -n "$pl_dry" ]] || mkdir -p "$run"
    for role in $NEEDED; do pl_train_role "$role" "$run" "$seed"; done
    t0=$SECONDS  # plans run in the foreground while earlier rollouts run beside them
    local before=$stages_run
    for method in $methods; do
      read -ra plan_extra <<< "$(pl_plan_flags "$method")"
      # a plan stream is made from the models of RUN/ its method plans with
      models=()
      for role in ${METHOD_TRAINS[$(pl_method "$method")]}; do
        models+=("$run/${ROLE_FILE[$role]}")
      done
      for i in "${!STREAM_TAGS[@]}"; do
        local tag=${STREAM_TAGS[$i]} what="$method${STREAM_TAGS[$i]//-/ }"
        ltl=()
        while IFS= read -r f; do ltl+=(--ltl-file "$f"); done <<< "${STREAM_FILES[$i]}"
        starts_flag=()
        [[ -z "${STREAM_STARTS_SEEDS[$i]}" ]] ||
          starts_flag=(--starts-seed "${STREAM_STARTS_SEEDS[$i]}")
        plans="$run/plans-$method$tag.jsonl"
        done_already "$plans" "${models[@]}" || stage "${prefix}plan $what seed $seed" \
          "$DOPPLER" plan "${ltl[@]}" "${subset[@]}" --env "$cur_env" --models "$run" \
          --method "${method%%+*}" --starts "$n_starts" "${starts_flag[@]}" --seed "$seed" \
          --threads 1 "${plan_extra[@]}" -o "$plans" $PL_REPLACE
        # A rollout is made from its plan stream. Its results dataset is written whole into a
        # temporary folder once the episodes have run, then renamed into place (write_dataset),
        # so the folder's own time is that of the write, after the plan was read: -nt compares
        # it. Its resume state, the finished chunks, is the sibling folder .NAME.partial.
        local rollout=("$DOPPLER" rollout "$plans" --video "$video" --threads 1 \
          "${rollout_extra[@]}")
        pl_rollout "$run/rollout-$method$tag.zarr" "${prefix}rollout $what seed $seed"
        (( ! perturb )) || pl_rollout "$run/rollout-$method$tag-perturb.zarr" \
          "${prefix}rollout $what perturb seed $seed" --perturb "${perturb_extra[@]}"
        [[ -z "$control_noise" ]] || pl_rollout "$run/rollout-$method$tag-noise.zarr" \
          "${prefix}rollout $what noise seed $seed" --control-noise "$control_noise"
      done
    done
    wait_all
    if [[ -z "$pl_dry" ]] && (( stages_run > before )); then
      printf '%s\t%s\n' "${prefix}plans + rollouts seed $seed" "$((SECONDS - t0))" >> "$timings"
    fi
  done
}

pipeline_main() {
  pl_parse_flags "$@"
  if [[ -z "${DOPPLER:-}" ]]; then
    if command -v doppler >/dev/null 2>&1; then DOPPLER=doppler
    else DOPPLER="$PIPELINE_ROOT/.venv/bin/doppler"; fi
  fi
  command -v "$DOPPLER" >/dev/null 2>&1 ||
    pl_fail "no doppler command ('$DOPPLER'); run 'make venv' or set DOPPLER"
  local envs
  if declare -F domain_envs >/dev/null; then envs=$(domain_envs "$env"); else envs=$env; fi
  cur_env=${envs%% *}
  methods=${methods:-$(pl_value METHODS)}
  pl_query_registry
  pl_resolve_methods "$methods"
  pl_needed_roles
  pl_check_variants "$envs"
  pl_check_splits "$envs"
  out=${out:-runs/$env-$preset}
  local e d n=0
  for e in $envs; do n=$((n + 1)); done
  # Models trained by other flags stop the run here, before anything is written (also with
  # --data-only, so that a table's first call finds them before its lanes start).
  for e in $envs; do
    cur_env=$e d=$(pl_env_dir "$e" "$n")
    pl_check_models "$d" "$d/data.zarr"
  done
  cur_env=${envs%% *}
  if [[ -n "$pl_dry" ]]; then
    out=$(realpath -m -- "$out") logs=/dev/null timings=/dev/null
  else
    mkdir -p "$out"
    out=$(cd "$out" && pwd)
    logs="$out/logs"
    mkdir -p "$logs"
    timings="$out/timings.tsv"
    [[ -f "$timings" && -z "$force" ]] || printf 'stage\tseconds\n' > "$timings"
  fi
  trap pl_cleanup EXIT
  trap 'pl_cleanup; trap - EXIT; exit 130' INT
  trap 'pl_cleanup; trap - EXIT; exit 143' TERM
  echo "== ${PIPELINE_NAME} --preset $preset --env $env: methods $methods; models per seed:" \
    "$NEEDED; splits $splits; out $out${pl_dry:+ (dry run)}" >&2

  results=()
  stages_run=0 PL_REMADE=()
  for e in $envs; do
    prefix=""
    if (( n > 1 )); then prefix="$e: "; fi
    pl_env_pipeline "$e" "$(pl_env_dir "$e" "$n")"
  done
  if (( pl_data_only )); then
    echo "== done: the data and the closure (--data-only)" >&2
    return 0
  fi
  [[ -z "$pl_results_list" ]] || printf '%s\n' "${results[@]}" > "$pl_results_list"
  if (( ! pl_report )); then
    echo "== done: ${#results[@]} rollout results (--no-report)" >&2
    return 0
  fi
  if [[ -n "$pl_dry" ]]; then
    stage report "$DOPPLER" report "${results[@]}" -o "$out/report" --paper --force
    return 0
  fi

  # The report is redone when a stage ran or its inputs changed (--methods, --seeds ...).
  local inputs="$out/report.inputs"
  if [[ -n "$force" ]] || (( stages_run > 0 )) || [[ ! -f "$out/report/summary.json" ]] ||
     [[ "$(printf '%s\n' "${results[@]}")" != "$(cat "$inputs" 2>/dev/null)" ]]; then
    stage report "$DOPPLER" report "${results[@]}" -o "$out/report" --paper --force
    printf '%s\n' "${results[@]}" > "$inputs"
  else
    echo "-- skip: report/ is up to date" >&2
  fi
  echo "== done: report $out/report/report.md, summary $out/report/summary.json" >&2
  local v
  for v in "$out"/seed-*/rollout-*.zarr.videos "$out"/*/seed-*/rollout-*.zarr.videos; do
    [[ -d "$v" ]] && echo "   videos: $v" >&2
  done
  echo "   timings: $timings" >&2
}
