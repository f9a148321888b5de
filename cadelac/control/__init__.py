"""Model predictive control: SQP-RTI tracking MPC on four prediction models, the EKF
baseline and a controller registry.

    from cadelac.control import make_controller, MPCSettings
    ctrl = make_controller("cadelac", "panda", residual=exported, settings=MPCSettings())
    ctrl.reset(q, qd)
    out = ctrl.step(q, qd, q_ref, qd_ref, z=z)      # q_ref, qd_ref: (N+1, 7) at 20 ms
    out.tau, out.status, out.t_total, out.t_model, out.qp_iterations
"""

from cadelac.codegen.build import FAST_BUILD, BuildInfo, BuildOptions, CompilationError
from cadelac.control.ekf import ExternalForceEKF, ForceEstimate
from cadelac.control.ekf_controller import EKFMPCController
from cadelac.control.mpc import MPCController, MPCStepResult
from cadelac.control.prediction_models import (
    ExternalTorquePrediction,
    NominalPrediction,
    OraclePrediction,
    PredictionModel,
    ResidualPrediction,
    build_prediction_model,
)
from cadelac.control.registry import (
    Controller,
    available_controllers,
    make_controller,
    register_controller,
)
from cadelac.control.residual import ResidualFunctions, random_delan_residual, zero_residual
from cadelac.control.settings import EKFSettings, MPCSettings

__all__ = [
    "FAST_BUILD",
    "BuildInfo",
    "BuildOptions",
    "CompilationError",
    "Controller",
    "EKFMPCController",
    "EKFSettings",
    "ExternalForceEKF",
    "ExternalTorquePrediction",
    "ForceEstimate",
    "MPCController",
    "MPCSettings",
    "MPCStepResult",
    "NominalPrediction",
    "OraclePrediction",
    "PredictionModel",
    "ResidualFunctions",
    "ResidualPrediction",
    "available_controllers",
    "build_prediction_model",
    "make_controller",
    "random_delan_residual",
    "register_controller",
    "zero_residual",
]
