#!/usr/bin/env bash
# The plant family over training seeds (docs/studies/adaptation_any_plant.md, "Over training
# seeds"): for each seed S, every plant's model trained again on the seed-0 dataset of
# runs/plant_family (mako_train --seed S), ball_beam_pos = ball_beam's model relabelled, then
# tuned in closed loop and evaluated with the default options (evaluation seed 0), into
# runs/pf_tsS. Needs `run.py` to have collected runs/plant_family first. Usage:
#   bash examples/plant_family/train_seeds.sh 1 2 && python examples/plant_family/seeds.py runs/plant_family runs/pf_ts1 runs/pf_ts2
set -euo pipefail
PY=${PY:-.venv/bin/python}
here=examples/plant_family
for S in "$@"; do
  d=runs/pf_ts$S
  for p in mass_spring thermal chemostat dc_motor ball_beam quad_tank cstr; do
    test -f $d/$p/${p}_mako.safetensors || $PY -m mako_train --data runs/plant_family/$p/$p.npz --out $d/$p \
      --preset quick --seed "$S" --quiet --tune none
  done
  mkdir -p $d/ball_beam_pos
  $PY $here/relabel.py $d/ball_beam/ball_beam_mako.safetensors $d/ball_beam_pos/ball_beam_pos_mako.safetensors \
    ball_beam_pos '[1, 0, 0, 0]'
  $PY $here/run.py --out $d --skip-train --tune --label after
done
