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
