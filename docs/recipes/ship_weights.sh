#!/usr/bin/env bash
# Ship new LunaNet weights and re-measure everything that depends on them (session 7).
#
#   CKPT=.train/real6/best.pt TAG=real6 bash docs/recipes/ship_weights.sh [STAGE ...]
#
# Run from the repository root with the real data (LUNANET_REAL_DIR, LUNANET_DEM_DIR). Stages,
# in order (all by default; name some to redo only those):
#   choose   candidate against the shipped file on validation data only (benchmarks/compare_weights,
#            both with FLIPS flip averaging, default 2: the detector's default since session 8);
#            stops here unless the candidate's mean pyramid F1 over the three sets is higher and
#            its WAC validation pyramid F1 is not lower (SHIP=force to override)
#   export   lunanet train --export (package weights + .sha256.json; threshold THRESHOLD, else
#            that of calibration.json)
#   noise    measured_noise.json of LunaNet, both worlds (training-region frames; trinary kept)
#   eval     real images (WAC val/test, NAC test; LunaNet: the trinary rows do not change),
#            held-out simulated frames (brightness SIM_BRIGHTNESS, default 1.0 0.7 1.3),
#            speed; the JSON under benchmarks/results/*_$TAG.json
#   mc       the paper's Monte Carlo in the worlds MC_WORLDS (default: real synthetic), all 280
#            trials of each (a run's digest holds the measured noise figures of its detectors,
#            so no trial of an earlier run, trinary's included, can be carried over)
# What is left by hand: the regression floors of tests/detect/test_lunanet_detector.py (run it
# with -k regression -s), the model card, the README's tables, docs/results/.
set -euo pipefail
: "${CKPT:?CKPT=checkpoint to ship}" "${TAG:?TAG=name of the weights}"
: "${LUNANET_REAL_DIR:?}" "${LUNANET_DEM_DIR:?}"
PY=${PY:-.venv/bin/python}
R=benchmarks/results
W=src/lunanet/detect/weights
STAGES=${*:-choose export noise eval mc}
has() { [[ " $STAGES " == *" $1 "* ]]; }
MC="--init perturbed --trajectories 100 --other-brightness-trajectories 20 --frames 120 \
--detectors lunanet,trinary --brightness 0.7,1.0,1.3 --workers 2 --quiet"

if has choose; then
  cand=$(dirname "$CKPT")/candidate.pt
  $PY -m lunanet train --export "$CKPT" --weights-out "$cand" ${THRESHOLD:+--threshold $THRESHOLD} \
      --quiet
  $PY -m benchmarks.compare_weights --real-dir "$LUNANET_REAL_DIR" --weights "shipped,$cand" \
      --flips "${FLIPS:-2}" --json $R/compare_weights_$TAG.json
  # Ship only what is better on the mean pyramid F1 of the three sets AND not worse on the
  # WAC validation set (the real imagery the detector issue is about).
  verdict=$($PY - $R/compare_weights_$TAG.json <<'PYEOF'
import json, sys
rows = json.load(open(sys.argv[1]))["rows"]
old = next(r for r in rows if r["weights"].split("@")[0] == "shipped")
new = next(r for r in rows if r is not old)
wac = next(iter(old["pyramid"]))
better = (new["mean_f1_pyramid"] > old["mean_f1_pyramid"]
          and new["pyramid"][wac]["f1"] >= old["pyramid"][wac]["f1"])
print("ship" if better else "keep")
PYEOF
)
  if [[ "$verdict" != ship && "${SHIP:-}" != force ]]; then
    echo "the shipped weights stay: $TAG does not beat them on validation data"; exit 0
  fi
fi
if has export; then
  $PY -m lunanet train --export "$CKPT" ${THRESHOLD:+--threshold $THRESHOLD} \
      --json $R/export_$TAG.json
fi
if has noise; then
  $PY -m benchmarks.bench_noise_model --world real --detectors lunanet --tracks 80 --per-track 5 \
      --out $R/measurement_noise_real.json --package-data $W/measured_noise.json
  $PY -m benchmarks.bench_noise_model --world synthetic --detectors lunanet --tracks 40 \
      --per-track 5 --out $R/measurement_noise_synthetic.json --package-data $W/measured_noise.json
fi
if has eval; then
  $PY benchmarks/eval_real.py --real-dir "$LUNANET_REAL_DIR" --sets wac-val,wac-test,nac-test \
      --detectors lunanet --lunanet-scales "1;1,0.5,0.25" --out $R/real_eval_$TAG.json
  for B in ${SIM_BRIGHTNESS:-1.0 0.7 1.3}; do
    for WORLD in real synthetic; do
      $PY -m lunanet evaluate-detector --world $WORLD --detector lunanet --frames 100 --seed 1 \
          --brightness $B --quiet --json $R/lunanet_eval_${WORLD}_heldout_b${B}_$TAG.json
    done
  done
  $PY -m lunanet bench --world synthetic --json $R/bench_$TAG.json
fi
if has mc; then
  for WORLD in ${MC_WORLDS:-real synthetic}; do
    NEW=runs/paper-$WORLD-$TAG
    $PY -m lunanet montecarlo --world $WORLD $MC --out "$NEW"
  done
fi
