# The project's deviations from the paper's training and data, its defaults until issue 13
# switched the defaults to the paper's (the README's "The defaults" says what each buys, with
# numbers). They were chosen in the ideal world (no rotor inertia, no friction), where the
# wrist's inertia is tiny; use them to reproduce the tables measured before the switch:
#   collect: the LQR weights positions by 1e4 (paper: Q = 100 I), a 10 rad/s position pole;
#   train:   Cholesky offset eps = 0.01 (paper: 0.1), the inertia prior 1e-3 (H~_ii / h_i)^2
#            and the self-motion prior 1.0 (nᵀ H~ n / h_n)^2 (paper: neither).
# The MPC section is the defaults' own (the torque cost on u - u_ref), so `eval` needs no flag.
#   cadelac collect --config deviations ...
#   cadelac train   --config deviations ...
collect:
  lqr:
    velocity_weight: 100.0
    position_weight: 10000.0
    r_weight: 0.05
train:
  model:
    eps: 0.01
  inertia_penalty: 0.001
  self_motion_penalty: 1.0
