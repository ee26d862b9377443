#!/usr/bin/env bash
# The LTL stages alone, in seconds (`make demo` runs the whole Maze2d pipeline): sample the
# paper's Maze2d task set with the committed seed, check it against data/tasks/ (doppler diff
# exits 1 if they differ), build the training closure and print its summary.
set -euo pipefail
out=${OUT:-runs/demo}
mkdir -p "$out"
echo "== sampling the paper's Maze2d task set into $out" >&2
doppler ltl-sample --template until --props p0..p5 --n 200 --quota 1:30,2:170 \
  --split 0.8 --test-depth 2 --seed 0 -o "$out/maze2d-until.txt" --force
echo "== checking it against the committed data/tasks/maze2d-until.txt" >&2
doppler diff data/tasks/maze2d-until.txt "$out/maze2d-until.txt"
doppler diff data/tasks/maze2d-until-train.txt "$out/maze2d-until-train.txt"
echo "== closure of the 160 training formulas" >&2
doppler closure "$out/maze2d-until-train.txt" --props p0..p5 -o "$out/closure.json" --force
echo "== closure written to $out/closure.json" >&2
