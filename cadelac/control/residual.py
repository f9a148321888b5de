"""The residual-dynamics interface the MPC consumes: four CasADi functions of (q, qd, qdd, z).

The trained context-aware residual DeLaN is exported (:mod:`cadelac.dynamics.export`, into the
functions of :mod:`cadelac.delan.functions`) as

    H_res(q, z)          -> H~ (nq, nq)   [kg·m²]   symmetric positive definite
    c_res(q, qd, z)      -> c~ (nq,)      [N·m]     Coriolis/centrifugal residual
    g_res(q, z)          -> g~ (nq,)      [N·m]     gravity-like residual dV~/dq
    tau_res(q, qd, qdd, z) -> H~ qdd + c~ + g~ + d~ [N·m]   (d~: friction, if any)

with ``z`` (nz,) the context, held constant over the MPC horizon. :class:`ResidualFunctions`
wraps exactly these four, checks their signatures, and gives them a content fingerprint for
the compiled-model cache.

Two forms: *constant* (the weights are numbers inside the expressions, so the generated code
and its cache key change with every trained model) and *parametric* (each function takes
the flattened weights ``theta`` as one more, last, input and :attr:`ResidualFunctions.theta`
holds the model's values: the code, hence the compiled library, depends on the architecture
only and one library serves every model of it). :meth:`ResidualFunctions.coerce` picks the
form from the export object (:mod:`cadelac.delan.functions`) and the MPC setting.

:func:`random_delan_residual` builds a synthetic residual of the
paper's architecture (tanh MLPs 30-20 on ``[cos q, sin q, z]``, ``L`` with softplus + eps
diagonal; the expression of :mod:`cadelac.delan.expression`) for tests and the benchmark;
:func:`zero_residual` one whose terms are all zero.
"""

from __future__ import annotations

import hashlib
import itertools
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from cadelac.control.settings import ResidualWeights
from cadelac.delan.architecture import DeLaNArchitecture
from cadelac.delan.functions import residual_casadi
from cadelac.delan.weights import DeLaNWeights, MLPWeights
from cadelac.errors import ConfigError


@dataclass(frozen=True, eq=False)
class ResidualFunctions:
    """The residual model as four CasADi Functions (see the module docstring).

    Attributes:
        H, c, g, tau: the functions; with ``theta`` each takes it as its last input.
        theta: the weights of the parametric form (read-only float64, (n_theta,)), or None
            for the constant form.
        architecture: for a residual DeLaN exported by :mod:`cadelac.dynamics.export`, its
            :class:`~cadelac.delan.architecture.DeLaNArchitecture` (None for other
            residuals): the compiled MPC then evaluates the terms with
            :mod:`cadelac.codegen.delan_kernel`.
        delan_weights: that DeLaN's flat weights (the same as ``theta`` in the parametric
            form; kept in the constant form too, for the kernel).
    """

    H: ca.Function
    c: ca.Function
    g: ca.Function
    tau: ca.Function
    theta: np.ndarray | None = None
    architecture: DeLaNArchitecture | None = None
    delan_weights: np.ndarray | None = None

    def __post_init__(self) -> None:
        nq = self.H.size1_out(0)
        nz = self.H.numel_in(1)
        extra: list[int] = []
        if self.theta is not None:
            theta = np.array(self.theta, dtype=float).reshape(-1)
            if not np.isfinite(theta).all():
                raise ConfigError("residual weights theta are not finite")
            theta.setflags(write=False)
            object.__setattr__(self, "theta", theta)
            extra = [theta.size]
        if self.architecture is not None:
            w = np.array(self.delan_weights, dtype=float).reshape(-1)
            if w.shape != (self.architecture.n_theta,) or not np.isfinite(w).all():
                raise ConfigError(
                    f"the DeLaN's weights must be {self.architecture.n_theta} finite numbers"
                )
            w.setflags(write=False)
            object.__setattr__(self, "delan_weights", w)
        expected = {
            "H_res": (self.H, [nq, nz, *extra], (nq, nq)),
            "c_res": (self.c, [nq, nq, nz, *extra], (nq, 1)),
            "g_res": (self.g, [nq, nz, *extra], (nq, 1)),
            "tau_res": (self.tau, [nq, nq, nq, nz, *extra], (nq, 1)),
        }
        for name, (f, n_in, out) in expected.items():
            if not isinstance(f, ca.Function):
                raise ConfigError(f"residual {name} must be a casadi.Function, got {type(f)}")
            sizes = [f.numel_in(i) for i in range(f.n_in())]
            if sizes != n_in or f.n_out() < 1 or (f.size1_out(0), f.size2_out(0)) != out:
                raise ConfigError(
                    f"residual {name}: inputs {sizes} / output {f.size_out(0)} do not match "
                    f"the expected inputs {n_in} / output {out}"
                )

    @property
    def nq(self) -> int:
        return int(self.H.size1_out(0))

    @property
    def nz(self) -> int:
        return int(self.H.numel_in(1))

    @property
    def parametric(self) -> bool:
        """Whether the weights are an input (``theta``) rather than constants."""
        return self.theta is not None

    @property
    def n_theta(self) -> int:
        return 0 if self.theta is None else int(self.theta.size)

    def fingerprint(self) -> str:
        """SHA-256 of the four functions' serialisations: the weights are included in the
        constant form, not in the parametric one (there it identifies the architecture)."""
        h = hashlib.sha256()
        h.update(b"parametric" if self.parametric else b"constant")
        for f in (self.H, self.c, self.g, self.tau):
            h.update(f.serialize().encode())
        return h.hexdigest()

    def constant(self) -> ResidualFunctions:
        """The constant form: ``theta`` substituted into the expressions (identity for a
        constant residual)."""
        if self.theta is None:
            return self
        theta = ca.DM(self.theta)

        def bind(f: ca.Function) -> ca.Function:
            args = f.sx_in()[:-1]
            return ca.Function(
                f.name(), args, [f(*args, theta)], f.name_in()[:-1], f.name_out()[:1]
            )

        return ResidualFunctions(
            bind(self.H),
            bind(self.c),
            bind(self.g),
            bind(self.tau),
            architecture=self.architecture,
            delan_weights=self.delan_weights,
        )

    @classmethod
    def coerce(cls, obj: Any, weights: ResidualWeights = "parameter") -> ResidualFunctions:
        """Accept a :class:`ResidualFunctions`, a mapping or an object with the four functions
        under the names ``H_res, c_res, g_res, tau_res`` (or ``H, c, g, tau``), plus
        ``theta`` for the parametric form.

        Args:
            obj: the residual model. An export object with a ``parametric()`` method (the
                constant export, :class:`~cadelac.delan.functions.ResidualCasadi`) is
                converted to the parametric form when ``weights="parameter"``.
            weights: the form wanted: ``"parameter"`` (weights as an input, where ``obj``
                allows it; a residual given only as constant functions stays constant) or
                ``"constant"`` (weights substituted).

        Raises:
            ConfigError: when one of the four functions is missing, or on an unbound
                parametric export (``theta`` None).
        """
        if weights not in ("parameter", "constant"):
            raise ConfigError(f"residual weights must be 'parameter' or 'constant': {weights!r}")
        if isinstance(obj, cls):
            return obj.constant() if weights == "constant" else obj
        if weights == "parameter" and callable(getattr(obj, "parametric", None)):
            obj = obj.parametric()

        def get(*names: str) -> Any:
            for n in names:
                if isinstance(obj, dict) and n in obj:
                    return obj[n]
                if hasattr(obj, n):
                    return getattr(obj, n)
            raise ConfigError(f"residual model lacks {names[0]} (got {type(obj).__name__})")

        has_theta = ("theta" in obj) if isinstance(obj, dict) else hasattr(obj, "theta")
        theta = get("theta") if has_theta else None
        if has_theta and theta is None:
            raise ConfigError("the parametric residual is not bound to weights (theta is None)")
        # An export of cadelac.delan.functions carries its DeLaN's architecture
        # (parametric form) or its weights (constant form).
        arch, flat = getattr(obj, "architecture", None), theta
        delan_weights: Any = getattr(obj, "weights", None)
        if arch is None and hasattr(delan_weights, "architecture"):
            arch, flat = delan_weights.architecture, delan_weights.flat()
        out = cls(
            H=get("H_res", "H"),
            c=get("c_res", "c"),
            g=get("g_res", "g"),
            tau=get("tau_res", "tau"),
            theta=theta,
            architecture=arch,
            delan_weights=None if arch is None else flat,
        )
        return out.constant() if weights == "constant" else out


def _random_weights(
    rng: np.random.Generator, sizes: Sequence[int], out_scale: float
) -> list[tuple[np.ndarray, np.ndarray]]:
    layers = []
    for i, (a, b) in enumerate(itertools.pairwise(sizes)):
        W = rng.normal(size=(b, a)) / np.sqrt(a)
        if i == len(sizes) - 2:
            W = W * out_scale
        layers.append((W, 0.1 * rng.normal(size=b)))
    return layers


def delan_residual_from_networks(
    nq: int,
    nz: int,
    inertia_weights: Sequence[tuple[np.ndarray, np.ndarray]],
    potential_weights: Sequence[tuple[np.ndarray, np.ndarray]],
    eps: float = 0.1,
    potential_scale: float = 1.0,
) -> ResidualFunctions:
    """Residual DeLaN terms from tanh-MLP weights ``[(W, b), ...]`` on ``[cos q, sin q, z]``.

    ``L`` entries = inertia-net outputs, diagonal first (softplus + eps) then the strictly
    lower triangle row-major; ``V~ = potential_scale · v``; the expression is
    :mod:`cadelac.delan.expression`'s. The result carries no DeLaN architecture, so the MPC
    evaluates it from its CasADi expressions, not with the C kernel.
    """

    def mlp(layers: Sequence[tuple[np.ndarray, np.ndarray]]) -> MLPWeights:
        Ws, bs = zip(*layers, strict=True)
        return MLPWeights(tuple(Ws), tuple(bs), "tanh")

    w = DeLaNWeights(nq, nz, eps, potential_scale, mlp(inertia_weights), mlp(potential_weights))
    ex = residual_casadi(w)
    return ResidualFunctions(H=ex.H_res, c=ex.c_res, g=ex.g_res, tau=ex.tau_res)


def random_delan_residual(
    nq: int = 7,
    nz: int = 10,
    hidden: Sequence[int] = (30, 20),
    seed: int = 0,
    eps: float = 0.1,
    inertia_scale: float = 0.3,
    potential_scale: float = 1.0,
) -> ResidualFunctions:
    """A synthetic residual of the paper's DeLaN architecture with random weights.

    Args:
        inertia_scale: scale of the inertia net's last layer (keeps H~ moderate).
        potential_scale: gain on the potential [J].
    """
    rng = np.random.default_rng(seed)
    n_in = 2 * nq + nz
    inertia = _random_weights(rng, [n_in, *hidden, nq * (nq + 1) // 2], inertia_scale)
    # Shift the diagonal pre-activations down so softplus(.) + eps stays near eps (small H~).
    W, b = inertia[-1]
    b = b.copy()
    b[:nq] -= 3.0
    inertia[-1] = (W, b)
    potential = _random_weights(rng, [n_in, *hidden, 1], 1.0)
    return delan_residual_from_networks(nq, nz, inertia, potential, eps, potential_scale)


def zero_residual(nq: int = 7, nz: int = 10) -> ResidualFunctions:
    """A residual whose H~, c~, g~ and tau~ are identically zero (CaDeLaC == nominal)."""
    q, qd, qdd, z = (ca.SX.sym(n, m) for n, m in (("q", nq), ("qd", nq), ("qdd", nq), ("z", nz)))
    zero = ca.SX.zeros(nq, 1)
    return ResidualFunctions(
        H=ca.Function("H_res", [q, z], [ca.SX.zeros(nq, nq)], ["q", "z"], ["H"]),
        c=ca.Function("c_res", [q, qd, z], [zero], ["q", "qd", "z"], ["c"]),
        g=ca.Function("g_res", [q, z], [zero], ["q", "z"], ["g"]),
        tau=ca.Function("tau_res", [q, qd, qdd, z], [zero], ["q", "qd", "qdd", "z"], ["tau"]),
    )
