#!/usr/bin/env bash
# The study of docs/results/study/summary.md, command by command (2 workers; each batch resumes if cut).
# Run from the repository root after `make demo` (or `make .venv/.installed`): bash docs/results/study/run.sh
#
# The grid is the issue's full grid; the ablations run 50 paired trials at 10 %/20 mm and 20 %/40 mm, the
# hard cell 100 per test (the defaults below; lower them for a quick look: every batch resumes and
# extends). Every ablation's paired baseline is the grid's cell (same seed, same trial index: the same
# true robots).
set -euo pipefail
B=.venv/bin/balance-harness
OUT=docs/results/study
W=${W:-2}
TRIALS_ABL=${TRIALS_ABL:-50}
CELLS_ABL=${CELLS_ABL:-m10_c20,m20_c40}
TRIALS_HARD=${TRIALS_HARD:-100}
TRIALS_MARGIN=${TRIALS_MARGIN:-50}

# 1. The full grid: Tests 1 and 2, 6 cells x 100 paired trials x classic, robust, robust_plus (3600 trials).
$B reproduce --trials 100 --workers "$W" --no-log --out $OUT/grid

# 2. Ablations, Test 1 (reach_far), one change each.
abl() {  # name, trials, then the --set arguments
  local name=$1 n=$2; shift 2
  $B batch scenarios/reach_far.toml --cells "$CELLS_ABL" --trials "$n" --workers "$W" --no-log \
    --set name=ablation_$name "$@" --out $OUT/ablations/$name
}
margin() { for c in classic robust robust_plus; do echo "--set controllers.$c.cp_margin=$1"; done; }
abl rotor_inertia_off "$TRIALS_ABL" --set rotor_inertia=false
abl exact_distal_coms "$TRIALS_ABL" --set 'uncertainty.exact_com_links=["arm_*", "head_*"]'  # grippers are locked
abl paper_bound "$TRIALS_ABL" --set 'controllers=["robust", "robust_plus"]' \
  --set controllers.robust.bound=paper --set controllers.robust_plus.bound=paper
# shellcheck disable=SC2046
abl cp_margin_0mm "$TRIALS_MARGIN" $(margin 0.0)
# shellcheck disable=SC2046
abl cp_margin_10mm "$TRIALS_MARGIN" $(margin 0.01)

# 3. Beyond the paper's grid: 30 % / 60 mm, both tests.
for t in reach_far reach_fast; do
  $B batch scenarios/$t.toml --trials "$TRIALS_HARD" --workers "$W" --no-log --set name=${t}_m30_c60 \
    --set 'uncertainty.mass_error_pct=[30.0]' --set 'uncertainty.com_error_mm=[60.0]' --out $OUT/hard/$t
done

# 4. Reports. Each ablation against the grid's same trials (paired: same seeds); the old reproduce-100
#    (no rotor inertia, grippers free: another link set, so other draws from the same seeds) unpaired.
for d in $OUT/ablations/* $OUT/hard/*; do $B report "$d"; done
for d in $OUT/ablations/*; do
  $B compare $OUT/grid/reach_far "$d" --paired --labels "as built" "$(basename "$d")" --out "$d/compare.md"
done
for t in reach_far reach_fast; do
  $B compare docs/results/reproduce-100/$t $OUT/grid/$t --labels "no rotor inertia" "as built" \
    --out $OUT/compare_$t.md
done
