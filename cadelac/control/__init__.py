"""Model predictive control: SQP-RTI tracking MPC on four prediction models, the EKF
baseline and a controller registry (see :func:`make_controller`)."""
