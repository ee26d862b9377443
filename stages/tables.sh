#!/usr/bin/env bash
# One command regenerates one of the paper's tables under the paper's protocol: every task of
# the split x 10 seeded starts x 3 model seeds (0 1 2), nominal and perturbed (Table III also
# with actuation noise), with the methods of that table, then `doppler report` over every
# seed's rollouts and the small files of the report into the results folder (docs/results/).
#
#   stages/tables.sh --table 1 --env maze2d-medium --preset small      # docs/results/table1-medium/
#   stages/tables.sh --table 4 --preset small --split val              # docs/results/val/table4/
#   stages/tables.sh --table 2 --preset tiny --seeds 0 --starts 1 --tasks 1 --results /tmp/r \
#     -- --collect-steps 3000 --diffusion-steps 40 --critic-steps 30   # a quick check
#
# Models and rollouts stay in --out (runs/tables/ENV-PRESET/, shared by the tables of one env:
# Table I large and Table IV train the same maze2d-large models once); the full report (with
# report.html) in runs/tables/reports/NAME-PRESET/. See docs/results/README.md for the layout.
set -euo pipefail

here=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
root=$(cd "$here/.." && pwd)

usage() {
  cat <<'EOF'
Usage: stages/tables.sh --table 1|2|3|4 [FLAGS] [-- STAGE-FLAGS]

Runs the pipeline of one table of the paper under its protocol (all tasks of the split x
--starts seeded starts x --seeds model seeds, nominal and --perturb rollouts) and writes the
report's small files (summary.json, report.md, episodes.csv.gz, figures) to the results folder.

  Table I    Maze2d (medium, large): diffuser ltldog-s ltldog-r doppler; train and test LTLs
  Table II   PushT: diffusion-policy ltldog-s ltldog-r doppler doppler+progress; train and
             test LTLs
  Table III  quadruped lab and office: ltldog-s doppler; the paper's formula of each room and
             the room's held-out formulas; also --control-noise 0.1
  Table IV   Maze2d-Large ablation: q-guidance doppler-iid (w/o diversity) doppler

Flags:
  --table 1|2|3|4       which table (required)
  --env ENV             Table I only: maze2d-medium or maze2d-large (default: both, one after
                        the other, into table1-medium/ and table1-large/)
  --preset tiny|small|paper   the stage scripts' preset (default small)
  --split test|val      test (default): the paper's evaluation, the train and test task files
                        (Table III: the paper's formula and the held-out test formulas) from
                        the test starts; val: the validation task files from the validation
                        starts (another --starts-seed), into RESULTS/val/NAME/
  --out DIR             models, rollouts and full reports (default runs/tables)
  --name NAME           the results folder's name (default table1-medium, table1-large or
                        tableN; Table I with --env only), e.g. table4-inpaint for Table IV
                        on other option models
  --results DIR         where the small files go (default docs/results, which holds the
                        protocol's runs only: any other preset, --seeds, --starts, --tasks or
                        STAGE-FLAGS need an explicit --results)
  --seeds "0 1 2"       model seeds (default: the protocol's 0 1 2)
  --starts N            seeded starts per task (default: the protocol's 10)
  --tasks N             only the first N tasks of each task file (a quick check)
  --lanes N             pipelines side by side, the seeds dealt among them, after the
                        dataset and closure are made once (default 2, at most one per
                        seed: the trainings, one thread each and most of a seed's time,
                        then use both cores of a 2-core machine; --lanes 1 runs the seeds
                        one after the other, its rollouts --jobs at a time)
  --jobs N              rollouts in parallel within a lane (default: 2 with one lane, else 1)
  --video N             mp4 of the first N episodes of each rollout (default 2; in --out)
  --dry-run             print the stage commands (one a line, on stdout) and the report's;
                        run nothing, write nothing
  -h, --help            this help
  -- STAGE-FLAGS        passed to stages/DOMAIN.sh after the table's flags (they win), e.g.
                        --collect-steps 3000 --diffusion-steps 40 --critic-steps 30

doppler is Algorithm 1 + 2 as published (argmax Q1; ζ, which the paper leaves open, as the
domain sets it). doppler+progress is the same models planned with --option-select progress,
an extension: its own row, doppler (select=progress), never beside the paper's figures.

Rerunning the same command skips what is done (models, plans and rollouts that exist; an
interrupted training or rollout resumes) and redoes the report. A missing task file of the
split, a method this doppler does not register, or a bad flag: one line, exit 2.
EOF
}

usage_error() { echo "tables.sh: $* (try --help)" >&2; exit 2; }
fail() { echo "tables.sh: error: $*" >&2; exit 1; }

table="" t_env="" preset=small split=test out=runs/tables results="" seeds="0 1 2" starts=10
tasks="" lanes=2 jobs="" video=2 dry="" stage_args=() t_name=""
while [[ $# -gt 0 ]]; do
  case "$1" in
    -h|--help) usage; exit 0 ;;
    --dry-run) dry=1; shift; continue ;;
    --) shift; stage_args=("$@"); break ;;
    --table|--env|--preset|--split|--out|--results|--seeds|--starts|--tasks|--lanes|--jobs|\
    --video|--name) ;;
    *) usage_error "unknown argument '$1'" ;;
  esac
  [[ $# -ge 2 ]] || usage_error "$1 needs a value"
  case "$1" in
    --table) table=$2 ;; --env) t_env=$2 ;; --preset) preset=$2 ;; --split) split=$2 ;;
    --out) out=$2 ;; --results) results=$2 ;; --seeds) seeds=$2 ;; --starts) starts=$2 ;;
    --tasks) tasks=$2 ;; --lanes) lanes=$2 ;; --jobs) jobs=$2 ;; --video) video=$2 ;;
    --name) t_name=$2 ;;
  esac
  shift 2
done

# The tables: the domain's stage script, the env(s) (--env of the script), the results name of
# each, the methods, the extra flags of the script. doppler is the paper's method (Algorithm 1
# + 2); doppler+progress (Table II) the --option-select progress extension on the same models,
# planned and rolled out beside it, reported as its own row. Table III runs no progress row: with
# the label-reading critic argmax Q1 beat the rule on both rooms' validation formulas, so the
# rule is no longer a choice the table has to show. Table I's baselines run twice on the same
# plans' models: as the stage runs them (the plan's rows, then the episode ends) and as the
# reference scripts the paper's baseline figures come from (the variant +hold: tracked for the
# env's episode limit, the last waypoint held), each its own row.
case "$table" in
  1) domain=maze2d extra=()
     methods="diffuser ltldog-s ltldog-r diffuser+hold ltldog-s+hold ltldog-r+hold doppler"
     case "$t_env" in
       "") envs="maze2d-medium maze2d-large" ;;
       maze2d-medium|maze2d-large) envs=$t_env ;;
       *) usage_error "--env must be maze2d-medium or maze2d-large for Table I, got '$t_env'" ;;
     esac ;;
  2) domain=pusht envs=pusht extra=()
     methods="diffusion-policy ltldog-s ltldog-r doppler doppler+progress" ;;
  3) domain=quadruped envs=both extra=(--control-noise 0.1) methods="ltldog-s doppler" ;;
  4) domain=maze2d envs=maze2d-large methods="q-guidance doppler-iid doppler" extra=() ;;
  "") usage_error "--table is required" ;;
  *) usage_error "--table must be 1, 2, 3 or 4, got '$table'" ;;
esac
[[ -z "$t_env" || $table == 1 ]] || usage_error "--env applies to --table 1 only"
if [[ -n "$t_name" ]]; then
  [[ $t_name =~ ^[A-Za-z0-9][A-Za-z0-9._-]*$ ]] ||
    usage_error "--name must be a folder name (letters, digits, . _ -), got '$t_name'"
  [[ $table != 1 || -n "$t_env" ]] ||
    usage_error "--name needs --env with --table 1 (without it Table I makes two folders)"
fi
case "$preset" in tiny|small|paper) ;; *)
  usage_error "--preset must be tiny, small or paper, got '$preset'" ;; esac
# The stage scripts' splits of each evaluation: test = the paper's (train + test LTLs; the
# quadruped's paper formula + held-out test formulas), val = the validation files.
case "$split" in
  test) if [[ $domain == quadruped ]]; then splits="paper test"; else splits="train test"; fi ;;
  val) splits=val ;;
  *) usage_error "--split must be test or val, got '$split'" ;;
esac
for v in starts lanes; do
  [[ ${!v} =~ ^[0-9]+$ ]] && (( ${!v} >= 1 )) ||
    usage_error "--$v must be a positive integer, got '${!v}'"
done
[[ -z "$tasks" || ( $tasks =~ ^[0-9]+$ && $tasks -ge 1 ) ]] ||
  usage_error "--tasks must be a positive integer, got '$tasks'"
[[ -z "$jobs" || ( $jobs =~ ^[0-9]+$ && $jobs -ge 1 ) ]] ||
  usage_error "--jobs must be a positive integer, got '$jobs'"
[[ $video =~ ^[0-9]+$ ]] || usage_error "--video must be an integer >= 0, got '$video'"
read -ra seeds_a <<< "$seeds"
(( ${#seeds_a[@]} >= 1 )) || usage_error "--seeds must name at least one seed"
for s in "${seeds_a[@]}"; do [[ $s =~ ^-?[0-9]+$ ]] || usage_error "--seeds must be integers"; done
(( lanes <= ${#seeds_a[@]} )) || lanes=${#seeds_a[@]}
[[ -n "$jobs" ]] || { if (( lanes == 1 )); then jobs=2; else jobs=1; fi; }
if [[ -z "$results" ]]; then
  [[ $preset == small && "${seeds_a[*]}" == "0 1 2" && $starts == 10 && -z "$tasks" &&
     ${#stage_args[@]} -eq 0 ]] ||
    usage_error "this run is not the paper's protocol at the small preset (docs/results holds" \
      "only those): give --results DIR"
  results=docs/results
fi

if [[ -z "${DOPPLER:-}" ]]; then
  if command -v doppler >/dev/null 2>&1; then DOPPLER=doppler
  else DOPPLER="$root/.venv/bin/doppler"; fi
fi
command -v "$DOPPLER" >/dev/null 2>&1 ||
  fail "no doppler command ('$DOPPLER'); run 'make venv' or set DOPPLER"
export DOPPLER
out=$(realpath -m -- "$out") results=$(realpath -m -- "$results")
cd "$root"

# The report's inputs as paths relative to the repository (so the committed summary names no
# folder outside it), when they lie inside it.
relative() { local p; for p in "$@"; do realpath -m --relative-base="$root" -- "$p"; done; }

# Kill the lanes (and the stages under them) on exit or a signal.
lane_pids=()
kill_tree() {
  local child
  for child in $(ps -o pid= --ppid "$1" 2>/dev/null); do kill_tree "$child"; done
  kill "$1" 2>/dev/null || true
}
list=""
cleanup() {
  local p
  for p in "${lane_pids[@]}"; do kill_tree "$p"; done
  [[ -z "$list" ]] || rm -f "$list"
}
trap cleanup EXIT
trap 'cleanup; trap - EXIT; exit 130' INT
trap 'cleanup; trap - EXIT; exit 143' TERM

# run_table ENV NAME: the pipeline of ENV (the stage script's --env) for this table, then the
# report into RESULTS/[val/]NAME/.
run_table() {
  local env=$1 name=$2 run_name=$1 dest tmp report_dir
  [[ $domain == quadruped ]] && run_name=quadruped
  local run="$out/$run_name-$preset"
  local args=(--preset "$preset" --env "$env" --methods "$methods" --starts "$starts"
              --splits "$splits" --video "$video" --out "$run" "${extra[@]}")
  [[ -n "$tasks" ]] && args+=(--tasks "$tasks")
  if [[ $split == val ]]; then
    dest="$results/val/$name" report_dir="$out/reports/val-$name-$preset"
  else
    dest="$results/$name" report_dir="$out/reports/$name-$preset"
  fi
  list=$(mktemp "${TMPDIR:-/tmp}/tables-results.XXXXXX")
  echo "=== tables.sh: Table $table ($name, split $split): $methods; seeds $seeds; $starts" \
    "starts; models and rollouts in $run; results $dest${dry:+ (dry run)}" >&2

  if [[ -n "$dry" ]]; then
    bash "$here/$domain.sh" "${args[@]}" --seeds "$seeds" --jobs "$jobs" "${stage_args[@]}" \
      --no-report --results-list "$list" --dry-run
  else
    if (( lanes > 1 )); then
      # The dataset and the closure once, then the seeds dealt among the lanes. All seeds are
      # named so that the stage's check of every existing model against its recorded command
      # (MODEL.cmd) stops the run before any lane starts training.
      bash "$here/$domain.sh" "${args[@]}" --seeds "$seeds" "${stage_args[@]}" --data-only
      local i j lane_seeds failed=""
      mkdir -p "$run/logs"
      lane_pids=()
      for (( i = 0; i < lanes; i++ )); do
        lane_seeds=""
        for (( j = i; j < ${#seeds_a[@]}; j += lanes )); do lane_seeds+=" ${seeds_a[$j]}"; done
        echo "=== lane $i: seeds$lane_seeds (log: $run/logs/lane-$i.log)" >&2
        bash "$here/$domain.sh" "${args[@]}" --seeds "${lane_seeds# }" --jobs "$jobs" \
          "${stage_args[@]}" --no-report 2> "$run/logs/lane-$i.log" &
        lane_pids+=("$!")
      done
      for (( i = 0; i < lanes; i++ )); do
        if ! wait "${lane_pids[$i]}"; then
          failed+=" $i"
          echo "=== lane $i FAILED; the end of $run/logs/lane-$i.log:" >&2
          tail -n 20 "$run/logs/lane-$i.log" >&2
        fi
      done
      lane_pids=()
      [[ -z "$failed" ]] || fail "lane(s)$failed failed; rerun the same command to resume"
    fi
    # Every seed in order (with lanes: all done, so every stage is skipped): the results list.
    bash "$here/$domain.sh" "${args[@]}" --seeds "$seeds" --jobs "$jobs" "${stage_args[@]}" \
      --no-report --results-list "$list"
  fi
  local inputs=()
  mapfile -t inputs < "$list"
  rm -f "$list"
  list=""
  mapfile -t inputs < <(relative "${inputs[@]}")
  (( ${#inputs[@]} > 0 )) || fail "the pipeline listed no rollout results"
  local report_cmd=("$DOPPLER" report "${inputs[@]}" -o "$(relative "$report_dir")" --paper
                    --force)
  if [[ -n "$dry" ]]; then
    printf '%q' "${report_cmd[0]}"; printf ' %q' "${report_cmd[@]:1}"; echo
    echo "# then: summary.json report.md *.png and episodes.csv (gzip -n) -> $dest/" >&2
    return 0
  fi
  echo "=== report: $report_dir" >&2
  "${report_cmd[@]}" > /dev/null
  # The small files into DEST, through a hidden sibling renamed into place.
  mkdir -p "$(dirname "$dest")"
  tmp=$(mktemp -d "$(dirname "$dest")/.$(basename "$dest").tmp-XXXXXX")
  cp "$report_dir/summary.json" "$report_dir/report.md" "$tmp/"
  local png
  for png in "$report_dir"/*.png; do [[ -e "$png" ]] && cp "$png" "$tmp/"; done
  if [[ -f "$report_dir/episodes.csv" ]]; then
    gzip -n -c "$report_dir/episodes.csv" > "$tmp/episodes.csv.gz"
  else
    echo "tables.sh: warning: this doppler's report wrote no episodes.csv: $dest has no" \
      "episodes.csv.gz" >&2
  fi
  rm -rf "$dest"
  mv "$tmp" "$dest"
  echo "=== done: $dest ($(ls "$dest" | wc -l) files)" >&2
}

for e in $envs; do
  case "$table/$e" in
    1/maze2d-medium) name=table1-medium ;;
    1/maze2d-large) name=table1-large ;;
    *) name=table$table ;;
  esac
  name=${t_name:-$name}
  run_table "$e" "$name"
done
