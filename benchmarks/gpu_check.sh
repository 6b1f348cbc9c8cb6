#!/usr/bin/env bash
# GPU recipe check (configs/gpu.yaml): train f_p and f_n for one garment in bf16, fit LBS, evaluate both on the
# held-out clips and print the figures; within 10 minutes on one H100 with an already simulated dataset.
#
#   DATA=runs/demo/data bash benchmarks/gpu_check.sh          # defaults: GARMENT=tshirt OUT=runs/gpu_check
#
# DATA is simulated first (PRESET, default demo, with JOBS processes) when it holds no dataset. SKINFREE is the
# command to run (default .venv/bin/skinfree, else $PYTHON -m skinfree.cli with src/ on the path); EXTRA adds
# training overrides (e.g. "--set max_minutes=2"), LBS_ARGS the baseline's. The last lines are the figures.
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${OUT:-runs/gpu_check}
DATA=${DATA:-$OUT/data}
GARMENT=${GARMENT:-tshirt}
PRESET=${PRESET:-demo}
JOBS=${JOBS:-$(nproc)}
CONFIG=${CONFIG:-configs/gpu.yaml}
if [ -z "${PYTHON:-}" ]; then
  if [ -x .venv/bin/python ]; then PYTHON=.venv/bin/python; else PYTHON=python3; fi
fi
if [ -z "${SKINFREE:-}" ]; then
  if [ -x .venv/bin/skinfree ]; then SKINFREE=.venv/bin/skinfree
  else export PYTHONPATH="$PWD/src${PYTHONPATH:+:$PYTHONPATH}"; SKINFREE="$PYTHON -m skinfree.cli"; fi
fi
start=$(date +%s)
"$PYTHON" - <<'P' 
import torch
print("device:", torch.cuda.get_device_name(0) if torch.cuda.is_available() else "no GPU (CPU run)")
P
if [ ! -f "$DATA/manifest.json" ]; then
  $SKINFREE data generate --preset "$PRESET" --out "$DATA" --jobs "$JOBS"
fi
t0=$(date +%s)
# shellcheck disable=SC2086
$SKINFREE train --config "$CONFIG" --data "$DATA" --out "$OUT/run" --set "data.templates=[$GARMENT]" ${EXTRA:-}
t1=$(date +%s)
# shellcheck disable=SC2086
[ -f "$OUT/lbs/baseline.json" ] || $SKINFREE baseline lbs --data "$DATA" --template "$GARMENT" --out "$OUT/lbs" --quiet ${LBS_ARGS:-}
$SKINFREE evaluate --runs "ours=$OUT/run" "lbs=$OUT/lbs" --data "$DATA" --out "$OUT/report" --no-images --quiet
end=$(date +%s)
echo "train: $((t1 - t0)) s for both networks; total $((end - start)) s"
