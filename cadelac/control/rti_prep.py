"""The compiled preparation phase of a real-time iteration: linearise the horizon and emit the
QP data (see :mod:`cadelac.control.ocp_qp` for the QP) in one C call.

``rti_prepare(X, U, p, X_ref, A_ref, w_ff, Q, R, tau_max, theta) -> (a, b, g, lbx, ubx,
check, defect, U_ref)``
evaluates the RK4 step and its Jacobians on all N intervals (N calls in sequence sharing
``p`` and ``theta``, or an OpenMP ``map`` over stages) and scatters ``A_k, B_k`` straight
into the QP's sparse constraint matrix ``a``, so nothing of size ~3500 crosses the
CasADi/numpy boundary (that conversion costs about as much as the QP): the outputs go to
HPIPM as CasADi matrices. ``check`` is the sum of all QP data (non-finite iff any entry is),
``defect = max |x_{k+1} - F(x_k, u_k)|``. Shapes: X (nx, N+1) with X[:, 0] the measured
state, U (nu, N), p (np,), X_ref (nx, N+1), A_ref (nu, N) reference accelerations [rad/s²],
Q (nx,), R (nu,), tau_max (nu,) [N·m], theta (n_theta,) the weights of a parametric residual
(size 0 for the others): set once per model, so the library of a parametric residual serves
every model of its architecture. The torque reference is ``U_ref = w_ff · sat(ID(q_ref,
qd_ref, A_ref; p) - tau_ext)`` (w_ff = 0: the paper's ``||u||_R``).

Also built: ``rk4_stage(x, u, p, theta) -> (x_next, A, B)`` (one interval, used by the EKF
and the tests) and ``inverse_dynamics_h(Q, QD, QDD, p, theta) -> TAU`` (the model's inverse
dynamics on N points, for a feed-forward torque reference).
"""

from __future__ import annotations

from pathlib import Path

import casadi as ca

import cadelac.codegen.delan_kernel as delan_kernel_module
from cadelac.codegen.build import BuildInfo, BuildOptions, load_or_build, source_digest
from cadelac.codegen.delan_kernel import DeLaNKernels, kernel_source, load_kernel
from cadelac.codegen.templates import source_path
from cadelac.control.arm_ode import ArmODE
from cadelac.control.discretisation import rk4_stage_function, rk4_stage_given_jacobian
from cadelac.control.ocp_qp import OcpQpLayout
from cadelac.errors import ConfigError


def _over_stages(
    f: ca.Function, N: int, threads: int, varying: list[ca.MX], shared: list[ca.MX]
) -> list[ca.MX]:
    """``f`` on N points: ``varying`` inputs by column (n, N), ``shared`` the same for all;
    outputs horizontally concatenated. Serially as N calls reading the shared inputs in
    place (a ``map`` would copy them N times: ~3400 weights of a parametric residual),
    with OpenMP as a ``map`` (shared inputs repeated)."""
    if threads > 1:
        mapped = f.map(N, "openmp")
        return list(mapped(*varying, *(ca.repmat(v, 1, N) for v in shared)))
    calls = [f.call([*(v[:, k] for v in varying), *shared]) for k in range(N)]
    return [ca.horzcat(*(c[i] for c in calls)) for i in range(f.n_out())]


PREP_NAMES = ("rti_prepare", "rk4_stage", "inverse_dynamics_h")

#: The modules whose source determines the generated code (part of the cache key). The
#: residual's own expressions enter through its fingerprint, the kernel's rendered source
#: through ``extra_sources``.
GENERATOR_SOURCES = (
    str(delan_kernel_module.__file__),
    str(source_path(delan_kernel_module.TEMPLATE)),
    *(
        str(Path(__file__).with_name(n))
        for n in (
            "sx_linalg.py",
            "symbolic_rnea.py",
            "arm_ode.py",
            "residual.py",
            "discretisation.py",
            "ocp_qp.py",
            "rti_prep.py",
        )
    ),
)


def build_prep_functions(
    ode: ArmODE,
    N: int,
    dt: float,
    steps: int = 1,
    threads: int = 1,
    frozen_residual_jacobian: bool = False,
    jacobian_stride: int = 1,
    kernel: DeLaNKernels | None = None,
) -> list[ca.Function]:
    """The functions of :data:`PREP_NAMES`, uncompiled.

    Args:
        ode: the model.
        N: horizon (intervals); dt: interval [s]; steps: RK4 steps per interval.
        threads: > 1 maps the stages with OpenMP.
        frozen_residual_jacobian: residual Jacobian once per interval (see
            :func:`~cadelac.control.discretisation.rk4_stage_function`); no effect without
            a residual.
        jacobian_stride: with ``frozen_residual_jacobian``, the residual's Jacobian is
            evaluated at the start of intervals 0, s, 2s, ... only and each value serves its
            s intervals (``s >= N``: once per step, at the measured state).
        kernel: the compiled DeLaN kernel, for a frozen DeLaN residual (see
            :meth:`ArmODE.build`).
    """
    if jacobian_stride < 1:
        raise ConfigError(f"jacobian_stride must be >= 1, got {jacobian_stride}")
    fns = ode.build(kernel if frozen_residual_jacobian else None)
    frozen = None
    if frozen_residual_jacobian and fns.residual_jacobian is not None:
        assert fns.ode_frozen is not None
        frozen = (fns.residual_jacobian, fns.ode_frozen)
    stage = rk4_stage_function(fns.ode_jacobian, dt, steps, frozen)
    nx, nu, n_p, n_th = ode.nx, ode.nu, ode.layout.size, ode.n_theta
    layout = OcpQpLayout(N, nx, nu)
    _, a_src = layout.constraint_structure()

    X = ca.MX.sym("X", nx, N + 1)
    U = ca.MX.sym("U", nu, N)
    p = ca.MX.sym("p", n_p)
    Xr = ca.MX.sym("X_ref", nx, N + 1)
    Ar = ca.MX.sym("A_ref", nu, N)
    w_ff = ca.MX.sym("w_ff")
    Qw = ca.MX.sym("Q", nx)
    Rw = ca.MX.sym("R", nu)
    tmax = ca.MX.sym("tau_max", nu)
    theta = ca.MX.sym("theta", n_th)
    th = [theta] if n_th else []  # only the functions of a parametric residual take it

    # Feed-forward torque reference u_ref = w_ff · sat(ID(q_ref, qd_ref, qdd_ref; p)).
    inv = fns.inverse_dynamics
    # The model is M qdd = u + tau_ext - n, so the input it needs is ID - tau_ext.
    (tau_id,) = _over_stages(inv, N, 1, [Xr[nu:, :N], Xr[:nu, :N], Ar], [p, *th])
    tau_id = tau_id - ca.repmat(p[ode.layout.tau_ext], 1, N)
    sat = ca.fmin(ca.fmax(tau_id, -ca.repmat(tmax, 1, N)), ca.repmat(tmax, 1, N))
    Ur = w_ff * sat
    if frozen is None or jacobian_stride == 1:
        Xn, A_all, B_all = _over_stages(stage, N, threads, [X[:, :N], U], [p, *th])
    else:
        # The residual Jacobian at the anchors 0, s, 2s, ..., each reused for s intervals
        # (passed per stage as one column vec(J~), since the stages take columns).
        nq = ode.nq
        anchors = list(range(0, N, jacobian_stride))
        Xa, Ua = X[:, anchors], U[:, anchors]
        (J_a,) = _over_stages(frozen[0], len(anchors), 1, [Xa[nq:, :], Xa[:nq, :], Ua], [p, *th])
        J_cols = [ca.vec(J_a[:, i * 2 * nq : (i + 1) * 2 * nq]) for i in range(len(anchors))]
        J_k = ca.horzcat(*(J_cols[k // jacobian_stride] for k in range(N)))
        given = rk4_stage_given_jacobian(frozen[1], dt, steps)
        xs, us, js = ca.MX.sym("x", nx), ca.MX.sym("u", nu), ca.MX.sym("J", 2 * nq * nq)
        ps, ths = ca.MX.sym("p", n_p), [ca.MX.sym("theta", n_th)] if n_th else []
        given_vec = ca.Function(
            "rk4_stage_given_jacobian_vec",
            [xs, us, js, ps, *ths],
            list(given(xs, us, ca.reshape(js, nq, 2 * nq), ps, *ths)),
        )
        Xn, A_all, B_all = _over_stages(given_vec, N, threads, [X[:, :N], U, J_k], [p, *th])
    vals = ca.vertcat(ca.vec(A_all), ca.vec(B_all), ca.MX(-1.0))
    a_nz = vals[[int(i) for i in a_src]]
    b = ca.vec(X[:, 1:] - Xn)
    gu = ca.repmat(Rw, 1, N) * (U - Ur)
    gx = ca.repmat(Qw, 1, N) * (X[:, 1:] - Xr[:, 1:])
    g = ca.vec(ca.vertcat(gu, gx))
    big = ca.MX(ca.inf * ca.DM.ones(nx, N))
    lbx = ca.vec(ca.vertcat(-ca.repmat(tmax, 1, N) - U, -big))
    ubx = ca.vec(ca.vertcat(ca.repmat(tmax, 1, N) - U, big))
    a = ca.MX(layout.constraint_structure()[0], a_nz)
    # NaN/inf anywhere in the model outputs propagates into this sum (a finiteness check
    # without moving the 3500 Jacobian entries to numpy).
    check = ca.sum1(a_nz) + ca.sum1(b) + ca.sum1(g)
    defect = ca.mmax(ca.fabs(b))
    prep = ca.Function(
        "rti_prepare",
        [X, U, p, Xr, Ar, w_ff, Qw, Rw, tmax, theta],
        [a, b, g, lbx, ubx, check, defect, Ur],
        ["X", "U", "p", "X_ref", "A_ref", "w_ff", "Q", "R", "tau_max", "theta"],
        ["a", "b", "g", "lbx", "ubx", "check", "defect", "U_ref"],
    )
    Qs, QDs, QDDs = (ca.MX.sym(n, ode.nq, N) for n in ("Q", "QD", "QDD"))
    inv_h = ca.Function(
        "inverse_dynamics_h",
        [Qs, QDs, QDDs, p, theta],
        _over_stages(inv, N, 1, [Qs, QDs, QDDs], [p, *th]),
        ["Q", "QD", "QDD", "p", "theta"],
        ["TAU"],
    )
    # The stage function again under its own (exported) name.
    xs, us, ps = ca.MX.sym("x", nx), ca.MX.sym("u", nu), ca.MX.sym("p", n_p)
    stage_f = ca.Function(
        "rk4_stage",
        [xs, us, ps, theta],
        list(stage(xs, us, ps, *th)),
        ["x", "u", "p", "theta"],
        ["x_next", "A", "B"],
    )
    return [prep, stage_f, inv_h]


def load_prep_functions(
    ode: ArmODE,
    N: int,
    dt: float,
    steps: int,
    frozen_residual_jacobian: bool,
    options: BuildOptions,
    jacobian_stride: int = 1,
) -> tuple[dict[str, ca.Function], BuildInfo]:
    """The functions of :data:`PREP_NAMES` from the cache, or generated and compiled once.

    The cache key covers the model fingerprint (for a parametric residual: its
    architecture, not its weights), N, dt, steps, the sensitivity mode, the OpenMP thread
    count, compiler flags and the generator's source code.
    """
    frozen = bool(frozen_residual_jacobian and ode.has_residual)
    # Strides >= N are the same code; only a frozen residual Jacobian has one.
    stride = min(int(jacobian_stride), N) if frozen else 1
    # Compiled, a frozen DeLaN residual is evaluated by the C kernel linked into the library.
    arch = ode.residual.architecture if ode.residual is not None else None
    use_kernel = frozen and options.compile and arch is not None
    extra = [kernel_source(arch)] if use_kernel and arch is not None else []

    def build() -> list[ca.Function]:
        kernel = None
        if use_kernel and arch is not None:
            kernel = load_kernel(arch, options)[0]
        return build_prep_functions(ode, N, dt, steps, options.threads, frozen, stride, kernel)

    parts = [
        ode.fingerprint(),
        source_digest(GENERATOR_SOURCES),
        f"N={N}",
        f"dt={dt!r}",
        f"steps={steps}",
        f"frozen={frozen}",
        *([f"stride={stride}"] if stride > 1 else []),  # stride 1 keeps its older key
    ]
    prefix = "mpc_residual" if ode.has_residual else "mpc_nominal"
    return load_or_build(
        prefix,
        parts,
        PREP_NAMES,
        build,
        options,
        extra,
    )
