# The defaults' model trained on data collected with a torque dither (collect's
# torque_dither: white Gaussian torque on the LQR's command, 4 N·m on joints 1-4 and 0.6 N·m
# on joints 5-7), beside the nominal MPC, on the episodes of friction.yaml (chirp: 100 episodes
# on 10 unseen payloads, direct mode; the figure eight and pick-place in robot mode;
# evaluation seed 7, the data's is 0). Only the collection differs from friction.yaml's
# `defaults` run, so the two compare cell by cell; friction.yaml's ekf and oracle cells are the
# same episodes.
#
#   cadelac benchmark bench/specs/dither.yaml --run dither=R --out OUT
#
# R: `cadelac collect --out paper_d40.h5 --set "torque_dither=[4,4,4,4,0.6,0.6,0.6]"`
#    (1.01 M samples), `cadelac train --data paper_d40.h5 --run R --preset quick`.
description: the defaults trained on dithered data, beside the nominal MPC
world: realistic
horizon: 12
seeds: [7]
runs:
  dither: runs/paper_dither
controllers:
  - nominal
  - cadelac
scenarios:
  chirp: {envs: 10, trajs: 10}
  lemniscate: {}
  pick-place: {}
settings:
  default: {}
