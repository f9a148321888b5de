# The MPC half of the paper-literal ablation: the same episodes as paper-literal.yaml, every
# MPC in the project's form (the torque cost on u - u_ref, no flange projection), with the
# paper-literal model. Beside paper-literal.yaml it says what the MPC's form alone buys. Since
# issue 13 this MPC form is the defaults' and the paper-literal training is the defaults', so
# this spec is also the defaults' benchmark on 100 chirp episodes.
#
#   cadelac benchmark bench/specs/paper-literal-project-mpc.yaml --run literal=R --out OUT
#
# R: as in paper-literal.yaml (the paper-literal model).
description: the paper-literal model and the baselines with the project's MPC form
world: realistic
horizon: 12
seeds: [7]
runs:
  literal: runs/paper_literal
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
  project: {residual_projection: none, torque_cost: feedforward}
