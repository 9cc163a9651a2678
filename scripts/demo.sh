#!/usr/bin/env bash
# The main job: one TIC learning trial (the project's best row by default) on the simulated cup through the full node graph
# (sim_hand, tracker, reactive_node, rollout_executor, learner as separate processes), every
# rollout recorded to MCAP, then the report (table and plots). Sets the project up first when needed.
# Extra arguments go to the experiment runner, e.g. scripts/demo.sh --objects bottle
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
"$ROOT/scripts/setup.sh"
# shellcheck source=env.sh
source "$ROOT/scripts/env.sh"
export ROS_DOMAIN_ID="${ROS_DOMAIN_ID:-42}"
OUT="${TIC_DEMO_OUT:-$ROOT/results/demo-$(date +%Y%m%d-%H%M%S)}"
echo "[demo] TIC learning on the simulated hand through the full graph; results in $OUT"
echo "[demo] (about 3-5 minutes: up to 11 rollouts of 4 s + a 10 s hold, each followed by a PILCO update)"
cd "$ROOT"
status=0
# The project's best row (tic_experiment.plan.BEST_ROW, the method we would hand a user; docs/experiment.md,
# "The project's best row"). The paper's TIC alone: scripts/demo.sh --rows tic
ROWS=(--rows "$(python -c 'from tic_experiment.plan import BEST_ROW; print(BEST_ROW)')")
for arg in "$@"; do
    if [[ "$arg" == --rows || "$arg" == --strategies ]]; then ROWS=(); fi
done
python -m tic_bringup.cli run tic_experiment experiment --backend graph "${ROWS[@]}" --objects cup \
    --trials 1 --out "$OUT" "$@" || status=$?
# What it learned and where everything is, whatever the trial's outcome.
python -m tic_experiment.demo_summary "$OUT"
exit "$status"
