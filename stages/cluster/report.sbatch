#!/usr/bin/env bash
#SBATCH --job-name=doppler-report
#SBATCH --ntasks=1
#SBATCH --cpus-per-task=2
#SBATCH --mem=16G
#SBATCH --time=01:00:00
# After every rollout array: merges each DIR/seed-S/rollout-*.parts/ into
# DIR/seed-S/rollout-*.zarr (`doppler merge`: stream order, the unsharded run's bytes) and writes
# the report over all of them to DIR/report/ (report.md, summary.json, figures). A merged
# rollout is skipped when it is there and not older than a part of this run's ROLLOUT_SHARDS
# (the local pipeline's rule, done_already); an out-of-date one is merged again with --force.
source "${DOPPLER_ROOT:?set by submit.sh}/stages/cluster/lib.sh"
cl_load
results=()
read -ra seeds_a <<< "$SEEDS"
for seed in "${seeds_a[@]}"; do
  for method in $RUN_METHODS; do
    for cond in $(cl_conditions); do
      name=$(cl_rollout_name "$method" "$cond")
      merged="$OUT/seed-$seed/$name.zarr"
      cl_merge_inputs "$OUT/seed-$seed" "$name" "$ROLLOUT_SHARDS"
      done_already "$merged" "${CL_INPUTS[@]}" || cl_step "merge $name seed $seed" "$DOPPLER" \
        merge "$OUT/seed-$seed/$name.parts" -o "$merged" $PL_REPLACE
      results+=("$merged")
    done
  done
done
cl_step report "$DOPPLER" report "${results[@]}" -o "$OUT/report" --paper --force
echo "== report: $OUT/report/report.md" >&2
