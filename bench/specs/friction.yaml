# The defaults (the paper's data and training, the MPC's torque cost on u - u_ref) with and
# without the residual's learned friction term, beside the baselines, on the episodes of
# paper-literal-project-mpc.yaml (chirp: 100 episodes on 10 unseen payloads, direct mode; the
# figure eight and pick-place in robot mode; evaluation seed 7, the data's is 0).
#
#   cadelac benchmark bench/specs/friction.yaml --run defaults=R0 --run friction=R1 --out OUT
#
# R0: `cadelac collect --out paper.h5` (1.01 M samples), `cadelac train --data paper.h5 --run R0
#     --preset quick`; R1: the same with `--set model.friction=viscous_coulomb`.
description: the defaults with and without the learned friction term, and the baselines
world: realistic
horizon: 12
seeds: [7]
runs:
  defaults: runs/paper_defaults
  friction: runs/paper_friction
controllers:
  - nominal
  - ekf
  - oracle
  - cadelac
scenarios:
  chirp: {envs: 10, trajs: 10}
  lemniscate: {}
  pick-place: {}
settings:
  default: {}
