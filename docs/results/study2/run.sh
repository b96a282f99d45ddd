#!/usr/bin/env bash
# Study 2 (docs/results/study2/summary.md), batch by batch: five controllers on Talos as built, with
# sensors, actuators and pushes, and Unitree G1. Every batch resumes where it was cut; with COMMIT=1 each
# finished batch is committed on its own, so the study can run over several sessions.
# Run from the repository root after `make demo` (or `make .venv/.installed`):
#   bash docs/results/study2/run.sh                 # every section, in order
#   bash docs/results/study2/run.sh push power      # only these sections
# Sections: grid zero_error hardware power push g1 throughput earlier.
set -euo pipefail
B=.venv/bin/balance-harness
OUT=docs/results/study2
W=${W:-2}
# the two new controllers get the scenarios' 5 mm capture-point margin, as the paper's three
FIVE=(--set controllers.robust_chance.cp_margin=0.005 --set controllers.estimated.cp_margin=0.005)
commit() {  # a finished batch directory, committed alone (COMMIT=1)
  if [ "${COMMIT:-0}" = 1 ]; then
    git add "$1" && { git diff --cached --quiet || git commit -q -m "study2: $1 (batch complete)"; }
  fi
}

# 1. The grid: Tests 1 and 2, 6 cells x 100 paired trials x five controllers (6000 trials).
grid() {
  $B reproduce --trials 100 --workers "$W" --no-log --out $OUT/grid "${FIVE[@]}"
  commit $OUT/grid
}

# 1b. The matched control: each test's zero-error robot under every controller (the same robot in every cell).
zero_error() {
  for t in reach_far reach_fast; do
    $B batch scenarios/$t.toml --trials 1 --workers "$W" --no-log "${FIVE[@]}" \
      --set 'uncertainty.mass_error_pct=[0.0]' --set 'uncertainty.com_error_mm=[0.0]' \
      --set name=${t}_zero_error --out $OUT/zero_error/$t
    $B report $OUT/zero_error/$t
    commit $OUT/zero_error/$t
  done
}

# 4. Sensors and actuators on Talos: Test 1 at 10 %/20 mm and 20 %/40 mm, 100 paired trials, five
#    controllers: the measured state, every sensor one tick (2 ms) late (no cited noise: docs/sensors.md);
#    torque tracking with a ±10 % gain error per joint and a 5 ms lag (true state, exact sensors).
hardware_batch() {  # name, then the --set arguments
  local name=$1; shift
  $B batch scenarios/reach_far.toml --cells m10_c20,m20_c40 --trials 100 --workers "$W" --no-log \
    "${FIVE[@]}" --set name=reach_far_$name "$@" --out $OUT/hardware/$name
  $B report $OUT/hardware/$name
  commit $OUT/hardware/$name
}
hardware() {
  hardware_batch measured --set 'sensors.state="measured"' --set sensors.force_torque.delay=1 \
    --set sensors.imu.delay=1 --set sensors.encoders.delay=1
  hardware_batch tracking --set sensors.exact=true --set actuators.gain_error_pct=10.0 --set actuators.lag=0.005
}

# 5. Power where it decides: the grid's 20 %/40 mm cell of each test grown from 100 to 400 paired trials
#    (the grid's 100 are its first 100: trial k's seed does not depend on the count).
power() {
  for t in reach_far reach_fast; do
    $B batch scenarios/$t.toml --cells m20_c40 --trials 400 --workers "$W" --no-log "${FIVE[@]}" \
      --out $OUT/grid/$t
    $B report $OUT/grid/$t
  done
  commit $OUT/grid
}

# 3. Pushes: a forward push on the torso for 0.1 s at six force levels around the thresholds (the same
#    levels for every controller; calibrated on 6 robots per level in the 10 %/20 mm cell), 50 paired robots
#    per level at 10 %/20 mm, five controllers. The trials last 6 s, 5 s after the push: near the threshold
#    a robot tips slowly and a 3 s trial ends before it is down (scenarios/g1_push.toml).
push_robot() {  # scenario, robot directory, then the forces [N]
  local scenario=$1 robot=$2; shift 2
  local dirs=()
  for f in "$@"; do
    $B batch scenarios/$scenario.toml --cells m10_c20 --trials 50 --workers "$W" --no-log "${FIVE[@]}" \
      --set duration=6.0 --set disturbance.0.force=$f \
      --out $OUT/push/$robot/${f}N
    dirs+=("$OUT/push/$robot/${f}N")
  done
  $B push-curves "${dirs[@]}" --cell m10_c20 --out $OUT/push/$robot
  commit $OUT/push/$robot
}
push() {
  push_robot g1_push g1 70 80 90 100 110 120
  push_robot push_recovery talos 200 220 240 260 280 300
}

# 3b. G1's reach over the grid's hardest cell, 20 %/40 mm: 100 paired trials, five controllers.
g1() {
  $B batch scenarios/g1_reach.toml --cells m20_c40 --trials 100 --workers "$W" --no-log --out $OUT/g1_reach
  $B report $OUT/g1_reach
  commit $OUT/g1_reach
}

# 6. Throughput: wall time per trial of the five-controller grid against the three-controller one, one cell
#    of each test (20 %/40 mm), the two run in turn on one machine; and the bench's reference_us.
throughput() {
  .venv/bin/python $OUT/throughput.py --out $OUT/throughput
  $B bench --json $OUT/throughput/bench.json
  commit $OUT/throughput
}

# 6b. The first study's ablations and harder cell (docs/results/study/) are kept, not re-run: their
#     controllers' numerics are unchanged, which a re-run of the first 3 robots of every batch checks.
earlier() {
  .venv/bin/python $OUT/spot_check.py --out $OUT/earlier --workers "$W"
  commit $OUT/earlier
}

sections=("$@")
[ ${#sections[@]} -gt 0 ] || sections=(grid zero_error hardware power push g1 throughput earlier)
for s in "${sections[@]}"; do
  case $s in
    grid|zero_error|hardware|power|push|g1|throughput|earlier) "$s" ;;
    *) echo "run.sh: unknown section '$s' (allowed: grid zero_error hardware power push g1 throughput earlier)" >&2; exit 2 ;;
  esac
done
