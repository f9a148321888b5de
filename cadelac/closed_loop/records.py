"""The one builder of an :class:`~cadelac.io.EpisodeRecord` from a closed loop's samples.

Collect, evaluate and deploy all log an episode the same way (``docs/dataset_format.md``):
sample ``k`` holds the measured state ``(q_k, qd_k)`` at ``t_k`` and the torque ``tau_k``
applied over ``[t_k, t_k + dt)``; the learner's acceleration is the forward difference
``qdd_k = (qd_{k+1} - qd_k) / dt`` of the *measured* velocity, so ``T`` samples need the
``T + 1`` states that close their periods; ``tau_nom_k = RNEA(q_k, qd_k, qdd_k)`` and
``tau_res_k = tau_k - tau_nom_k`` (:func:`cadelac.robot.residual.residual_samples`).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from cadelac.io import EpisodeRecord
from cadelac.io.schema import AttrValue
from cadelac.robot.nominal import NominalModel
from cadelac.robot.payload import Payload
from cadelac.robot.residual import residual_samples


def measured_record(
    nominal: NominalModel,
    *,
    env_id: int,
    traj_id: int,
    payload: Payload,
    seed: int,
    q0: np.ndarray,
    t: np.ndarray,
    q: np.ndarray,
    qd: np.ndarray,
    tau: np.ndarray,
    dt: float,
    q_ref: np.ndarray,
    qd_ref: np.ndarray,
    qdd_ref: np.ndarray,
    qdd_true: np.ndarray | None = None,
    coeff_a: np.ndarray | None = None,
    coeff_b: np.ndarray | None = None,
    extra_arrays: Mapping[str, np.ndarray] | None = None,
    extra_attrs: Mapping[str, AttrValue] | None = None,
) -> EpisodeRecord:
    """The record of ``T`` samples, with the residuals computed from the measured states.

    Args:
        nominal: the nominal model whose RNEA gives ``tau_nom``.
        env_id, traj_id, seed: the episode's identity (see :class:`~cadelac.io.EpisodeRecord`).
        payload: the payload logged as ``payload_mass`` [kg] / ``payload_com`` [m].
        q0: the initial configuration logged [rad], (nq,).
        t: sample times [s], (T,).
        q, qd: measured states [rad], [rad/s], (T + 1, nq): the last row only closes the
            finite difference of sample ``T - 1`` and is not logged.
        tau: torque applied over each period [N·m], (T, nq).
        dt: the sample period [s] of the finite difference.
        q_ref, qd_ref, qdd_ref: the reference at the samples, (T, nq).
        qdd_true: the true acceleration [rad/s²], (T, nq); None where only the measured
            one exists (a real robot): ``qdd`` is logged in its place.
        coeff_a, coeff_b: the excitation's Fourier coefficients (collected datasets).
        extra_arrays, extra_attrs: further per-sample arrays and attributes.
    """
    res = residual_samples(nominal, q, qd, tau, dt)
    return EpisodeRecord(
        env_id=env_id,
        traj_id=traj_id,
        payload_mass=payload.mass,
        payload_com=payload.com_array,
        seed=seed,
        q0=q0,
        t=t,
        q=q[:-1],
        qd=qd[:-1],
        qdd=res.qdd,
        qdd_true=res.qdd if qdd_true is None else qdd_true,
        tau=tau,
        tau_nom=res.tau_nom,
        tau_res=res.tau_res,
        q_ref=q_ref,
        qd_ref=qd_ref,
        qdd_ref=qdd_ref,
        coeff_a=coeff_a,
        coeff_b=coeff_b,
        extra_arrays=dict(extra_arrays or {}),
        extra_attrs=dict(extra_attrs or {}),
    )
