"""Model predictive control: SQP-RTI tracking MPC on four prediction models, the EKF
baseline and one typed builder per controller.

    from cadelac.control import cadelac_mpc, MPCSettings
    ctrl = cadelac_mpc(nominal, exported, MPCSettings())
    ctrl.reset(q, qd)
    out = ctrl.step(q, qd, q_ref, qd_ref, z=z)      # q_ref, qd_ref: (N+1, 7) at 20 ms
    out.tau, out.status, out.t_total, out.t_model, out.qp_iterations
"""

from cadelac.codegen.build import FAST_BUILD, BuildInfo, BuildOptions, CompilationError
from cadelac.control.controllers import cadelac_mpc, ekf_mpc, nominal_mpc, oracle_mpc
from cadelac.control.ekf import ExternalForceEKF, ForceEstimate
from cadelac.control.ekf_controller import EKFMPCController
from cadelac.control.lqr import ComputedTorqueLQR, LQRConfig, lqr_gain
from cadelac.control.mpc import MPCController, MPCStepResult
from cadelac.control.prediction_models import (
    ExternalTorquePrediction,
    NominalPrediction,
    OraclePrediction,
    PredictionModel,
    ResidualPrediction,
    build_prediction_model,
)
from cadelac.control.residual import ResidualFunctions, random_delan_residual, zero_residual
from cadelac.control.settings import EKFSettings, MPCSettings

__all__ = [
    "FAST_BUILD",
    "BuildInfo",
    "BuildOptions",
    "CompilationError",
    "ComputedTorqueLQR",
    "EKFMPCController",
    "EKFSettings",
    "ExternalForceEKF",
    "ExternalTorquePrediction",
    "ForceEstimate",
    "LQRConfig",
    "MPCController",
    "MPCSettings",
    "MPCStepResult",
    "NominalPrediction",
    "OraclePrediction",
    "PredictionModel",
    "ResidualFunctions",
    "ResidualPrediction",
    "build_prediction_model",
    "cadelac_mpc",
    "ekf_mpc",
    "lqr_gain",
    "nominal_mpc",
    "oracle_mpc",
    "random_delan_residual",
    "zero_residual",
]
