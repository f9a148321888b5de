# The defaults' model trained on 1000 payloads (2 trajectories each: 1,001,000 samples, about
# the paper's 1.01 M) with and without context supervision (the encoder taught the payload's
# point mass), beside the nominal MPC, on the episodes of friction.yaml (chirp: 100 episodes on
# 10 unseen payloads, direct mode; the figure eight and pick-place in robot mode; evaluation
# seed 7, the data's is 0).
#
#   cadelac benchmark bench/specs/payloads.yaml --run free=R0 --run taught=R1 \
#       --run taught_friction=R2 --run free_friction=R3 --out OUT
#
# data: `cadelac collect --envs 1000 --trajs 2 --out e1000.h5` (1,001,000 samples);
# R0: `cadelac train --data e1000.h5 --run R0 --preset quick`; R1: the same with
#     `--set context_supervision=1` (33 min each with --set threads=1, two side by side on 2
#     cores). Measured (README, "Teaching the encoder the payload"): free 32.7 / 57.7 / 14.6
#     mm, taught 50.8 / 33.2 / 34.0, nominal 158.2 / 134.3 / 111.6; 4 min 5 s with 2 workers.
# R2: R1 with `--set model.friction=viscous_coulomb` (the friction term, independent of z);
#     measured 52.2 / 29.6 / 24.2 mm (35 min of training, 3 min for its cells).
#     `--epochs 240`: 50.7 / 28.0 / 23.3 mm; resumed to 360 (`--resume --epochs 360`):
#     43.2 / 35.7 / 22.0.
# R3: R0 with `--set model.friction=viscous_coulomb` (the free context with the friction term);
#     measured 30.5 / 36.5 / 14.3 mm (seed 1: 28.8 / 44.1 / 14.1).
description: 1000 training payloads, the context free or taught the payload (each with or without the friction term), beside the nominal MPC
world: realistic
horizon: 12
seeds: [7]
runs:
  free: runs/e1000_free
  taught: runs/e1000_taught
  taught_friction: runs/e1000_taught_friction
  free_friction: runs/e1000_free_friction
controllers:
  - nominal
  - cadelac
scenarios:
  chirp: {envs: 10, trajs: 10}
  lemniscate: {}
  pick-place: {}
settings:
  default: {}
