# The paper's formulation taken literally (`--config paper-literal`), in the realistic world,
# with the nominal, EKF and oracle MPCs beside it, every MPC in the paper's form (no flange
# projection, the torque cost on u itself). The README's "Paper-literal at the paper's scale"
# table; chirp in direct mode on 100 unseen payload episodes, the figure eight (0.3 / 1.3 /
# 2.3 kg) and pick-place in robot mode (the paper's 1 kHz law), evaluation seed 7.
#
#   cadelac benchmark bench/specs/paper-literal.yaml --run literal=R --out OUT
#
# R: `cadelac collect --config paper-literal --out lit.h5` (1.01 M samples) then
#    `cadelac train --config paper-literal --data lit.h5 --run R --preset quick`.
description: the paper's literal formulation in the realistic world, beside nominal, EKF and oracle
world: realistic
horizon: 12
seeds: [7]
runs:
  literal: runs/paper_literal
controllers:
  - nominal
  - ekf-paper
  - ekf
  - oracle
  - cadelac
scenarios:
  chirp: {envs: 10, trajs: 10}
  lemniscate: {}
  pick-place: {}
settings:
  paper: {residual_projection: none, torque_cost: absolute}
