#!/usr/bin/env bash
# PushT critic trials at the small preset (docs/experiments/pusht.md, the "Tried" notes), with the
# commands of stages/pusht.sh (doppler only, no perturbation, no video):
#   bench/pusht-critic-trial.sh data          collect + label + closure into runs/pusht-small-600
#   bench/pusht-critic-trial.sh diffusion S   option diffusion of seed S
#   bench/pusht-critic-trial.sh critic S NAME [FLAGS...]
#       train-critic FLAGS on seed S's diffusion model into runs/pusht-NAME/seed-S (NAME base:
#       train-critic's defaults, the stage's critic before Table II's rerun, into
#       runs/pusht-small-600/seed-S), then plan and roll out 36 tasks x 10 starts
#   bench/pusht-critic-trial.sh plan S CRITIC NAME [FLAGS...]
#       plan (with plan FLAGS) and roll out on the models of `critic S CRITIC` into
#       runs/pusht-CRITIC-NAME/seed-S (the models linked, not copied)
# Each step skips what is already there; `doppler report` summarizes the rollouts.
set -euo pipefail
cd "$(dirname "$0")/.."
usage() { sed -n 2,13p "$0" >&2; exit 2; }
[[ $# -ge 1 ]] || usage
B=.venv/bin/doppler
D=runs/pusht-small-600
T=data/tasks
# critic_dir S NAME: the run folder of `critic S NAME`
critic_dir() { if [[ $2 == base ]]; then echo $D/seed-$1; else echo runs/pusht-$2/seed-$1; fi; }
# evaluate R S [PLAN FLAGS...]: the stage's doppler plan and rollout on the models in R
evaluate() {
  local R=$1 S=$2; shift 2
  [[ -e $R/plans-doppler.jsonl ]] || $B plan --ltl-file $T/pusht-until-train.txt --ltl-file $T/pusht-until-test.txt --env pusht --models $R --method doppler --starts 10 --seed $S --threads 1 "$@" -o $R/plans-doppler.jsonl
  [[ -e $R/rollout-doppler.zarr ]] || $B rollout $R/plans-doppler.jsonl --video 0 --threads 1 --resume -o $R/rollout-doppler.zarr
}
case $1 in
  data)
    mkdir -p $D
    [[ -e $D/data.zarr/data/labels ]] || { $B collect --env pusht --steps 200000 --seed 0 -o $D/data.zarr --force; $B label $D/data.zarr; }
    [[ -e $D/closure.json ]] || $B closure $T/pusht-until-train.txt --env pusht -o $D/closure.json ;;
  diffusion)
    [[ $# -ge 2 ]] || usage
    S=$2; mkdir -p $D/seed-$S
    [[ -e $D/seed-$S/diffusion.pt ]] || $B train-diffusion $D/data.zarr -o $D/seed-$S/diffusion.pt --preset small --threads 1 --seed $S --resume ;;
  critic)
    [[ $# -ge 3 ]] || usage
    S=$2; NAME=$3; shift 3
    R=$(critic_dir $S $NAME)
    mkdir -p $R
    [[ -e $R/diffusion.pt ]] || ln -s "$(realpath $D/seed-$S/diffusion.pt)" $R/diffusion.pt
    [[ -e $R/critic.pt ]] || $B train-critic $D/data.zarr --diffusion $R/diffusion.pt --closure $D/closure.json -o $R/critic.pt --preset small --threads 1 --seed $S --resume "$@"
    evaluate $R $S ;;
  plan)
    [[ $# -ge 4 ]] || usage
    S=$2; CRITIC=$3; NAME=$4; shift 4
    SRC=$(critic_dir $S $CRITIC)
    R=runs/pusht-$CRITIC-$NAME/seed-$S
    [[ -e $SRC/critic.pt ]] || { echo "pusht-critic-trial.sh: no $SRC/critic.pt (run: critic $S $CRITIC)" >&2; exit 2; }
    mkdir -p $R
    for f in diffusion.pt critic.pt; do [[ -e $R/$f ]] || ln -s "$(realpath $SRC/$f)" $R/$f; done
    evaluate $R $S "$@" ;;
  *) echo "pusht-critic-trial.sh: unknown step '$1' (data, diffusion, critic, plan)" >&2; exit 2 ;;
esac
