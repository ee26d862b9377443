#!/usr/bin/env bash
# Every domain's pipeline at the tiny preset (a few episodes, a few hundred training steps at
# most) into one folder, then one report over all of them: the check that the whole chain
# still works, in minutes on a 2-core CPU (tests/stages/test_pipelines.py runs it in CI).
#
#   stages/smoke.sh --out /tmp/smoke
#   stages/smoke.sh --out /tmp/smoke --domains "maze2d pusht" --methods "doppler doppler-iid"
#
# Layout: DIR/maze2d/, DIR/pusht/, DIR/quadruped/ (each a stages/<domain>.sh run, with its own
# report and timings.tsv; the quadruped runs both rooms), DIR/report/ over all domains.
#
# Flags:
#   --out DIR          output folder (default runs/smoke)
#   --domains "..."    which pipelines (default "maze2d pusht quadruped")
#   --parallel         run the domains' pipelines at the same time (each one's log goes to
#                      DIR/DOMAIN.log; a failing one's tail is shown): faster on 2 cores,
#                      since a pipeline is mostly one process at a time
#   --force            rerun every stage
#   -h, --help         this help
# Any other flag goes to every domain's pipeline after the smoke sizes, so it overrides them
# (see stages/maze2d.sh --help), e.g. --methods all, --video 0, --no-perturb, --jobs 1.
set -euo pipefail

here=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
out=runs/smoke domains="maze2d pusht quadruped" force="" parallel=0 pass=()
while [[ $# -gt 0 ]]; do
  case "$1" in
    -h|--help) sed -n '2,23p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
    --out|--domains)
      [[ $# -ge 2 ]] || { echo "smoke.sh: $1 needs a value (try --help)" >&2; exit 2; }
      if [[ $1 == --out ]]; then out=$2; else domains=$2; fi
      shift 2 ;;
    --force) force=--force; shift ;;
    --parallel) parallel=1; shift ;;
    *) pass+=("$1"); shift ;;
  esac
done
for d in $domains; do
  [[ -f "$here/$d.sh" && $d != smoke ]] ||
    { echo "smoke.sh: --domains: unknown domain '$d' (maze2d, pusht, quadruped)" >&2; exit 2; }
done
[[ -n "${domains// /}" ]] || { echo "smoke.sh: --domains is empty (try --help)" >&2; exit 2; }

# The smoke sizes: 1 task of each file from 1 start, 1 seed, doppler, short training.
sizes=(--preset tiny --tasks 1 --starts 1 --seeds 0 --methods doppler --collect-steps 3000
       --diffusion-steps 40 --critic-steps 30 --video 1)
mkdir -p "$out"
out=$(cd "$out" && pwd)
t0=$SECONDS
pids=()
for d in $domains; do
  if (( parallel )); then
    echo "=== smoke: $d (log: $out/$d.log)" >&2
    bash "$here/$d.sh" "${sizes[@]}" --out "$out/$d" $force "${pass[@]}" 2> "$out/$d.log" &
    pids+=("$!")
  else
    echo "=== smoke: $d" >&2
    bash "$here/$d.sh" "${sizes[@]}" --out "$out/$d" $force "${pass[@]}"
  fi
done
failed=""
if (( parallel )); then
  trap 'kill "${pids[@]}" 2>/dev/null || true' EXIT
  i=0
  for d in $domains; do
    if ! wait "${pids[$i]}"; then
      failed+=" $d"
      echo "=== smoke: $d FAILED; the end of $out/$d.log:" >&2
      tail -n 20 "$out/$d.log" >&2
    fi
    i=$((i + 1))
  done
  trap - EXIT
fi
[[ -z "$failed" ]] || { echo "smoke.sh: error: failed:$failed" >&2; exit 1; }
results=()
for d in $domains; do mapfile -t -O "${#results[@]}" results < "$out/$d/report.inputs"; done

if [[ -n "$force" || ! -f "$out/report/summary.json" ]] ||
   [[ "$(printf '%s\n' "${results[@]}")" != "$(cat "$out/report.inputs" 2>/dev/null)" ]] ||
   [[ -n "$(find "${results[@]}" -maxdepth 0 -newer "$out/report/summary.json")" ]]; then
  echo "=== smoke: report over all domains" >&2
  doppler=${DOPPLER:-$(command -v doppler || echo "$here/../.venv/bin/doppler")}
  "$doppler" report "${results[@]}" -o "$out/report" --paper --force > "$out/report.out"
  printf '%s\n' "${results[@]}" > "$out/report.inputs"
else
  echo "=== smoke: report/ is up to date" >&2
fi
echo "=== smoke: $domains in $((SECONDS - t0)) s; report $out/report/report.md" >&2
