# The paper's formulation taken literally (Schulze, Peters, Arenz: "Context-Aware Deep
# Lagrangian Networks for Model Predictive Control", Tables I-III), with none of the
# project's deviations. Since issue 13 the defaults are the paper's in collect and train, so
# what this file changes is the MPC's torque cost; the other keys say the paper's values
# explicitly, so that the file keeps meaning the paper whatever the defaults become:
#   collect: the LQR's Q = diag(100 * 1_14) (as the defaults; `--config deviations`: 1e4 on
#            positions), no torque dither on its command (as the defaults);
#   train:   Cholesky offset eps = 0.1, no inertia prior, no self-motion prior (as the
#            defaults; `--config deviations`: 0.01 and both priors);
#   eval:    the residual without the flange projection, the torque cost on u itself
#            (Eq. 8; the defaults penalise u - u_ref).
# Use it for all three commands:
#   cadelac collect --config paper-literal ...
#   cadelac train   --config paper-literal ...
#   cadelac eval    --config paper-literal ...
# Each command reads its own section; flags and --set still win over it.
collect:
  torque_dither: []
  lqr:
    velocity_weight: 100.0
    position_weight: 100.0
    r_weight: 0.05
train:
  model:
    eps: 0.1
  inertia_penalty: 0.0
  self_motion_penalty: 0.0
eval:
  mpc:
    residual_projection: none
    torque_cost: absolute
