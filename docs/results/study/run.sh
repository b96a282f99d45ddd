#!/usr/bin/env bash
# The study of docs/results/study/summary.md, command by command (2 workers; each batch resumes if cut).
# Run from the repository root after `make demo` (or `make .venv/.installed`): bash docs/results/study/run.sh
set -euo pipefail
B=.venv/bin/balance-harness
OUT=docs/results/study
W=2

# 1. The full grid: Tests 1 and 2, 6 cells x 100 paired trials x classic, robust, robust_plus (3600 trials).
$B reproduce --trials 100 --workers $W --no-log --out $OUT/grid

# 2. Ablations, Test 1 (reach_far), cells 10 %/20 mm and 20 %/40 mm, 50 paired trials, one change each.
abl() {  # name, then the --set arguments
  local name=$1; shift
  $B batch scenarios/reach_far.toml --cells m10_c20,m20_c40 --trials 50 --workers $W --no-log \
    --set name=ablation_$name "$@" --out $OUT/ablations/$name
}
# (no baseline run: the grid's cells m10_c20 and m20_c40 are it, trial for trial: the same seeds)
abl rotor_inertia_off --set rotor_inertia=false
abl cp_margin_0mm --set balance.cp_margin=0.0
abl cp_margin_10mm --set balance.cp_margin=0.01
abl paper_bound --set balance.robust_bound=paper
abl exact_distal_coms --set 'uncertainty.exact_com_links=["arm_*", "head_*"]'  # the grippers are locked

# 3. Beyond the paper's grid: 30 % / 60 mm, 100 paired trials, both tests.
for t in reach_far reach_fast; do
  $B batch scenarios/$t.toml --trials 100 --workers $W --no-log --set name=${t}_m30_c60 \
    --set 'uncertainty.mass_error_pct=[30.0]' --set 'uncertainty.com_error_mm=[60.0]' --out $OUT/hard/$t
done

# 4. Reports.
for d in $OUT/ablations/* $OUT/hard/*; do $B report "$d"; done
$B compare docs/results/reproduce-100/reach_far $OUT/grid/reach_far --labels "no rotor inertia" "as built" \
  --out $OUT/compare_reach_far.md
$B compare docs/results/reproduce-100/reach_fast $OUT/grid/reach_fast --labels "no rotor inertia" "as built" \
  --out $OUT/compare_reach_fast.md
