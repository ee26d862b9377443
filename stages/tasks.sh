#!/usr/bin/env bash
# Regenerates the committed task sets in data/tasks/ (each file's first line names the
# command that made it). `doppler diff` against the committed files must report equal.
set -euo pipefail
out=${1:-data/tasks}
mkdir -p "$out"
force=${FORCE:+--force}
# The paper's Maze2d set: 200 Until formulas over p0..p5 (30 of depth 1, 170 of depth 2),
# 160 train and 40 test, all test formulas of depth 2 (unseen in training).
doppler ltl-sample --template until --props p0..p5 --n 200 --quota 1:30,2:170 \
  --split 0.8 --test-depth 2 --seed 0 -o "$out/maze2d-until.txt" $force
# PushT: all 36 Until formulas over p0..p3, 30 train and 6 test (depth 2).
doppler ltl-sample --template until --props p0..p3 --all --split 0.833 --test-depth 2 \
  --seed 0 -o "$out/pusht-until.txt" $force
# PushT avoidance: G ~p and G (~p & ~q), 4 + 6 formulas.
doppler ltl-sample --template avoid --props p0..p3 --all --seed 0 -o "$out/pusht-avoid.txt" $force
# Quadruped rooms: every Until formula over the room's four locations; they include the
# paper's real-robot tasks ~table U (screen & (~kitchen U door)) and
# ~door U (corridor & (~table U seat)).
doppler ltl-sample --template until --props table,screen,kitchen,door --all --seed 0 \
  -o "$out/quadruped-lab.txt" $force
doppler ltl-sample --template until --props door,corridor,table,seat --all --seed 0 \
  -o "$out/quadruped-office.txt" $force
# Validation and held-out sets (every setting the paper leaves open is chosen on validation
# episodes, whose starts come from another --starts-seed than the test starts). --exclude keeps
# a set away from the listed sets as written and after one progression step, both ways.
# Maze2d: 40 Until tasks of the test split's distribution (the sampler's, conditioned on
# depth 2), none of the 200 train/test formulas.
doppler ltl-sample --template until --props p0..p5 --n 40 --quota 2:40 \
  --exclude "$out/maze2d-until.txt" --seed 0 -o "$out/maze2d-until-val.txt" $force
# PushT and the quadruped rooms: every Until formula over the 4 propositions with distinct
# propositions is a train/test (PushT) or training (rooms) task, so the held-out sets are
# two-level Untils that revisit a proposition (same propositions, operators and nesting).
revisit_note=(--note "No Until formula over these 4 propositions with distinct propositions is left
outside the training/test sets, so held-out formulas are two-level Untils that revisit one
proposition (template until-revisit): the operators and nesting the critic was trained on,
none of the excluded formulas nor one progression step of one (and no step of these is one).")
doppler ltl-sample --template until-revisit --props p0..p3 --n 6 \
  --exclude "$out/pusht-until.txt" --seed 0 "${revisit_note[@]}" \
  --note "Validation starts come from another --starts-seed than the test starts." \
  -o "$out/pusht-until-val.txt" $force
for room in lab:table,screen,kitchen,door office:door,corridor,table,seat; do
  name=quadruped-${room%%:*}
  doppler ltl-sample --template until-revisit --props "${room#*:}" --n 10 \
    --exclude "$out/$name.txt" --seed 0 "${revisit_note[@]}" \
    --note "Validation set: choose settings on it; the held-out test set is $name-test.txt." \
    -o "$out/$name-val.txt" $force
  doppler ltl-sample --template until-revisit --props "${room#*:}" --n 10 \
    --exclude "$out/$name.txt" --exclude "$out/$name-val.txt" --seed 0 "${revisit_note[@]}" \
    --note "Held-out test set: formulas of no training task; its validation set is $name-val.txt." \
    -o "$out/$name-test.txt" $force
done
