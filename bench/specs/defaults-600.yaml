# Today's defaults on the paper's 600 chirp episodes (unseen payloads, direct mode, evaluation
# seed 7, the data's is 0) beside the nominal MPC: the episodes of paper.yaml, whose baselines
# (ekf, rls, oracle, ...) do not depend on the data or the training, so their cells there stay
# valid for this model.
#
#   cadelac benchmark bench/specs/defaults-600.yaml --run defaults=R --out OUT
#
# R: `cadelac collect --out paper.h5` (1.01 M samples) then
#    `cadelac train --data paper.h5 --run R --preset quick`.
description: today's defaults on the paper's 600 chirp episodes, beside the nominal MPC
world: realistic
horizon: 12
seeds: [7]
runs:
  defaults: runs/paper_defaults
controllers:
  - nominal
  - cadelac
scenarios:
  chirp: {envs: 30, trajs: 20}
settings:
  default: {}
