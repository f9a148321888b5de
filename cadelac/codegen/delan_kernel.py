"""Hand-written C kernels of the residual DeLaN, called from the MPC's generated code.

``K(q, qd, z, theta) -> (H~ (nq, nq), n~ (nq,))`` with ``n~ = c~ + g~ + d~`` (the values the
RK4 points of the frozen-sensitivity model need; ``d~`` the friction term where the
architecture has one) and ``K_jac(q, qd, a, z, theta) -> J~ = ∂(H~ a + n~)/∂(q, qd)``
(nq, 2 nq), exact. The equations and how the kernel evaluates
them are in the template's header, ``cadelac/codegen/c/delan_kernel.in.c``; this module
fills the template for one architecture (:class:`~cadelac.delan.architecture.DeLaNArchitecture`)
and compiles it.

Why C by hand: CasADi's SX code of these terms is straight-line code of tens of thousands
of scalar instructions (the Jacobian several times more, and minutes of gcc), while the MPC
evaluates the terms at 4 RK4 points on each of its N intervals per step; the kernels are a
few dense passes in loops (timings: ``bench/bench_mpc.py``). The source depends on the
architecture only, so one compiled kernel serves every trained model of it; it is compiled
once into the cache (for the Python-side Functions) and linked into the MPC's library
(:func:`cadelac.codegen.build.load_or_build`'s ``extra_sources``).

Parity with the CasADi expression of :mod:`cadelac.delan` is tested (values and Jacobian).
"""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import NamedTuple

import casadi as ca

from cadelac.codegen.build import BuildOptions, compile_c_library
from cadelac.codegen.templates import render
from cadelac.delan.architecture import DeLaNArchitecture, MLPArchitecture
from cadelac.delan.layout import tril_layout
from cadelac.errors import ConfigError

#: The template, under ``cadelac/codegen/c/``.
TEMPLATE = "delan_kernel.in.c"
#: The kernel's code for each hidden activation (``NI_ACT``/``NP_ACT``).
_ACTIVATIONS = {"tanh": 0, "softplus": 1}


def _c_list(values: list[int]) -> str:
    return ", ".join(map(str, values))


def _sparsity(rows: int, cols: int) -> list[int]:
    """CasADi's compressed-column sparsity of a dense (rows, cols) matrix."""
    colind = [j * rows for j in range(cols + 1)]
    return [rows, cols, *colind, *(list(range(rows)) * cols)]


def _check(arch: DeLaNArchitecture) -> None:
    for net, n_out in ((arch.inertia, arch.n_tril), (arch.potential, 1)):
        w = net.widths
        if net.activation not in _ACTIVATIONS:
            raise ConfigError(f"the DeLaN kernel supports tanh/softplus, not {net.activation!r}")
        if w[0] != arch.n_in or w[-1] != n_out or len(w) < 2:
            raise ConfigError(f"MLP widths {w} do not fit nq={arch.nq}, nz={arch.nz}")


def kernel_name(arch: DeLaNArchitecture) -> str:
    """C symbol of the kernel of ``arch`` (unique per architecture)."""
    return "cadelac_delan_" + hashlib.sha256(arch.key().encode()).hexdigest()[:16]


def _net_fields(prefix: str, net: MLPArchitecture) -> dict[str, object]:
    return {
        f"{prefix}_layers": len(net.widths) - 1,
        f"{prefix}_n_widths": len(net.widths),
        f"{prefix}_widths": _c_list(list(net.widths)),
        f"{prefix}_activation": _ACTIVATIONS[net.activation],
    }


def kernel_source(arch: DeLaNArchitecture) -> str:
    """The C source of the kernel (CasADi's external-function API) for ``arch``.

    Raises:
        ConfigError: for an architecture the kernel does not support.
    """
    _check(arch)
    nq, nz = arch.nq, arch.nz
    rows, cols = tril_layout(nq)
    sparsity = {
        "sp_in0": _sparsity(nq, 1),  # q
        "sp_in1": _sparsity(nq, 1),  # qd
        "sp_in2": _sparsity(nz, 1),  # z
        "sp_in3": _sparsity(arch.n_theta, 1),  # theta
        "sp_out0": _sparsity(nq, nq),  # H~
        "sp_out1": _sparsity(nq, 1),  # n~
        "sp_jac": _sparsity(nq, 2 * nq),  # J~
    }
    fields: dict[str, object] = {
        "kernel": kernel_name(arch),
        "architecture": arch.key(),
        "nq": nq,
        "nz": nz,
        "n_in": arch.n_in,
        "n_tril": arch.n_tril,
        "eps": repr(arch.eps),  # repr: the shortest text that reads back as the same double
        "friction": int(arch.has_friction),
        "friction_velocity": repr(float(arch.friction_velocity)),
        "max_width": max(*arch.inertia.widths, *arch.potential.widths),
        "max_layers": max(len(arch.inertia.widths), len(arch.potential.widths)) - 1,
        **_net_fields("inertia", arch.inertia),
        **_net_fields("potential", arch.potential),
        "tril_rows": _c_list(rows.tolist()),
        "tril_cols": _c_list(cols.tolist()),
    }
    for name, values in sparsity.items():
        fields[name] = _c_list(values)
        fields[name + "_size"] = len(values)
    return render(TEMPLATE, fields)


class DeLaNKernels(NamedTuple):
    """The compiled kernels of one architecture, as CasADi (external) Functions."""

    terms: ca.Function  # (q, qd, z, theta) -> (H~ (nq, nq), n~ = c~ + g~ + d~ (nq,))
    jacobian: ca.Function  # (q, qd, a, z, theta) -> J~ (nq, 2 nq)


def load_kernel(arch: DeLaNArchitecture, options: BuildOptions) -> tuple[DeLaNKernels, str]:
    """The kernels of ``arch`` as CasADi Functions (compiled once into the cache) and their
    C source (to link into a library that calls them): the terms
    ``(q, qd, z, theta) -> (H~, n~)`` and the Jacobian
    ``(q, qd, a, z, theta) -> J~ = ∂(H~ a + n~)/∂(q, qd)`` (nq, 2 nq).

    Raises:
        ConfigError: unsupported architecture.
        CompilationError: the compiler failed.
    """
    source = kernel_source(arch)
    name = kernel_name(arch)
    lib: Path = compile_c_library(name, source, options)
    kernels = DeLaNKernels(ca.external(name, str(lib)), ca.external(name + "_jac", str(lib)))
    return kernels, source
