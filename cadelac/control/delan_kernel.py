"""Hand-written C kernels for the residual DeLaN, called from the MPC's generated code.

``K(q, qd, z, theta) -> (H~ (nq, nq), n~ (nq,))`` with ``n~ = c~ + g~``: the values the RK4
points of the frozen-sensitivity model need. With ``x = [cos q, sin q, z]`` and the networks
of :mod:`cadelac.dynamics.casadi_export` (same weight layout ``theta``):

    raw = MLP_L(x),  L_ii = softplus(raw_i) + eps,  L_ij = raw_k (strictly lower),  H~ = L Lᵀ
    c~ = Ḣ~ qd - ½ ∇_q (qdᵀ H~ qd)
       = L̇ y + L ẏ - ½ ∇_q |y|²,    y = Lᵀ qd,  ẏ = L̇ᵀ qd,  L̇ = dL/dq · qd
    g~ = ∇_q V~,    V~ = s_V MLP_V(x)

``L̇`` is one forward tangent of the inertia MLP along ``ẋ = [-sin q ⊙ qd, cos q ⊙ qd, 0]``,
``∇_q |y|²`` one reverse sweep with the adjoint ``∂(½|y|²)/∂L_ij = y_j qd_i`` and ``g~`` one
reverse sweep of the potential MLP: five dense passes, as loops over contiguous columns
that gcc vectorises.

``K_jac(q, qd, a, z, theta) -> J~ = ∂(H~ a + c~ + g~)/∂(q, qd)`` (nq, 2 nq), exact: the same
passes carried forward in the nq directions of q (forward-over-forward for ``L``, ``L̇``;
forward-over-reverse for the Hessians of ``½|y|²`` and ``V~``), then

    ∂τ~/∂q_m  = L_m (Lᵀa) + L (L_mᵀ a) + ∂(Ḣ~ qd)/∂q_m - ∇²_q(½|y|²)[:, m] + ∇²_q V~[:, m]
    ∂τ~/∂qd   = Ḣ~ + M - Mᵀ,      M[:, m] = H~_m qd = L_m y + L (L_mᵀ qd)

(``L_m = ∂L/∂q_m``; with the inertia scale beta the caller passes ``beta a``).

Why: CasADi's SX code of these terms is ~20k scalar instructions of straight-line code
(~10 µs per evaluation here, measured through CasADi; the Jacobian ~115k, ~50 s of gcc
and ~45 µs), the kernels ~2.7 µs and ~19 µs (measured in a C loop), and the MPC evaluates
the terms at 4 RK4 points on each of N = 12 intervals per step. The source depends on the
architecture only (:class:`DeLaNArchitecture`), so one compiled kernel serves every trained
model of it; it is compiled once into the cache (for the Python-side Functions) and linked
into the MPC's library (:func:`cadelac.control.compiled.load_or_build`'s ``extra_sources``).

Parity with the SX export is tested (values and Jacobian).
"""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import TYPE_CHECKING, NamedTuple

import casadi as ca

from cadelac.control.compiled import BuildOptions, compile_c_library
from cadelac.errors import ConfigError

if TYPE_CHECKING:  # the control package does not import torch (cadelac.dynamics does)
    from cadelac.dynamics.casadi_export import DeLaNArchitecture, MLPArchitecture

_ACTIVATIONS = {"tanh": 0, "softplus": 1}


def _tril_layout(nq: int) -> tuple[list[int], list[int]]:
    """Rows and columns of L's entries in network-output order (as
    :func:`cadelac.dynamics.delan.tril_layout`): the diagonal, then the strictly lower
    triangle row-major."""
    lower = [(i, j) for i in range(nq) for j in range(i)]
    return list(range(nq)) + [i for i, _ in lower], list(range(nq)) + [j for _, j in lower]


def _c_array(name: str, values: list[int], ctype: str = "int") -> str:
    return f"static const {ctype} {name}[{len(values)}] = {{{', '.join(map(str, values))}}};\n"


def _sparsity(rows: int, cols: int) -> list[int]:
    """CasADi's compressed-column sparsity of a dense (rows, cols) matrix."""
    colind = [j * rows for j in range(cols + 1)]
    return [rows, cols, *colind, *(list(range(rows)) * cols)]


def _check(arch: DeLaNArchitecture) -> None:
    for net, n_out in ((arch.inertia, arch.nq * (arch.nq + 1) // 2), (arch.potential, 1)):
        w = net.widths
        if net.activation not in _ACTIVATIONS:
            raise ConfigError(f"the DeLaN kernel supports tanh/softplus, not {net.activation!r}")
        if w[0] != 2 * arch.nq + arch.nz or w[-1] != n_out or len(w) < 2:
            raise ConfigError(f"MLP widths {w} do not fit nq={arch.nq}, nz={arch.nz}")


def kernel_name(arch: DeLaNArchitecture) -> str:
    """C symbol of the kernel of ``arch`` (unique per architecture)."""
    return "cadelac_delan_" + hashlib.sha256(arch.key().encode()).hexdigest()[:16]


def _net_constants(prefix: str, net: MLPArchitecture) -> str:
    return (
        f"#define {prefix}_LAYERS {len(net.widths) - 1}\n"
        + _c_array(f"{prefix}_W", list(net.widths))
        + f"#define {prefix}_ACT {_ACTIVATIONS[net.activation]}\n"
    )


def kernel_source(arch: DeLaNArchitecture) -> str:
    """The C source of the kernel (CasADi's external-function API) for ``arch``.

    Raises:
        ConfigError: for an architecture the kernel does not support.
    """
    _check(arch)
    nq, nz = arch.nq, arch.nz
    rows, cols = _tril_layout(nq)
    name = kernel_name(arch)
    max_w = max(*arch.inertia.widths, *arch.potential.widths)
    max_layers = max(len(arch.inertia.widths), len(arch.potential.widths)) - 1
    sp = {
        "in": [_sparsity(nq, 1), _sparsity(nq, 1), _sparsity(nz, 1), _sparsity(arch.n_theta, 1)],
        "out": [_sparsity(nq, nq), _sparsity(nq, 1)],
        "jac": [_sparsity(nq, 2 * nq)],
    }
    sp_c = "".join(
        _c_array(f"SP_{d}{i if d != 'jac' else ''}", v, "casadi_int")
        for d, vs in sp.items()
        for i, v in enumerate(vs)
    )
    header = (
        "/* Generated by cadelac.control.delan_kernel for " + arch.key() + " */\n"
        "#include <math.h>\n#include <string.h>\n"
        "#ifndef casadi_int\n#define casadi_int long long int\n#endif\n"
        "typedef double real;\n"
        f"#define NQ {nq}\n#define NZ {nz}\n#define NIN {2 * nq + nz}\n"
        f"#define NL {len(rows)}\n#define EPS {arch.eps!r}\n#define MAXW {max_w}\n"
        f"#define MAXL {max_layers}\n"
        + _net_constants("NI", arch.inertia)
        + _net_constants("NP", arch.potential)
        + _c_array("TR", rows)
        + _c_array("TC", cols)
        + sp_c
    )
    return header + _BODY.replace("KERNEL", name)


_BODY = r"""
static inline real softplus(real a) { return fmax(a, 0.0) + log1p(exp(-fabs(a))); }
static inline real sigmoid(real a) { return 1.0 / (1.0 + exp(-a)); }

/* y = W x (+ b), W column-major (n_out, n_in). */
#define INLINE static inline __attribute__((always_inline))
/* Everything below is inlined into the kernel and its layer loops unrolled, so gcc sees the
   constant widths (NI_W, NP_W) and emits fixed-length, vectorised loops (2.3x faster than
   the same code with run-time sizes, measured). */
INLINE void matvec(const real* W, const real* x, real* y, int n_out, int n_in, const real* b) {
  for (int i = 0; i < n_out; ++i) y[i] = b ? b[i] : 0.0;
  for (int j = 0; j < n_in; ++j) {
    const real xj = x[j];
    const real* c = W + (long)j * n_out;
    for (int i = 0; i < n_out; ++i) y[i] += c[i] * xj;
  }
}

/* x = W^T y for the first n_in columns of W (n_out, .). */
INLINE void matTvec(const real* W, const real* y, real* x, int n_out, int n_in) {
  for (int j = 0; j < n_in; ++j) {
    const real* c = W + (long)j * n_out;
    real s = 0.0;
    for (int i = 0; i < n_out; ++i) s += c[i] * y[i];
    x[j] = s;
  }
}

/* An MLP (hidden activation act, linear output) at x; its weight matrices' pointers into
   theta go to Ws, the hidden activations' derivatives to d[l*MAXW + i]. With xd (first nxd
   inputs of the tangent, the others zero): the output tangent to outd. Returns theta after
   the net. (mlp_jac below walks the layers the same way, carrying the q-Jacobians too; this
   one stays lean: it runs at every RK4 point.) */
INLINE const real* mlp(const real* th, int layers, const int* w, int act, const real* x,
                       const real* xd, int nxd, const real** Ws, real* d, real* out,
                       real* outd) {
  real h[MAXW], a[MAXW], t[MAXW], u[MAXW];
  memcpy(h, x, sizeof(real) * w[0]);
#pragma GCC unroll 16
  for (int l = 0; l < layers; ++l) {
    const int n_in = w[l], n_out = w[l + 1];
    const real* W = th;
    const real* b = th + (long)n_in * n_out;
    Ws[l] = W;
    th = b + n_out;
    const int last = (l == layers - 1);
    matvec(W, h, last ? out : a, n_out, n_in, b);
    if (xd) {
      if (l == 0) matvec(W, xd, last ? outd : u, n_out, nxd, 0);
      else matvec(W, t, last ? outd : u, n_out, n_in, 0);
    }
    if (last) break;
    real* dl = d + l * MAXW;
    for (int i = 0; i < n_out; ++i) {
      if (act == 0) {
        h[i] = tanh(a[i]);
        dl[i] = 1.0 - h[i] * h[i];
      } else {
        h[i] = softplus(a[i]);
        dl[i] = sigmoid(a[i]);
      }
      if (xd) t[i] = dl[i] * u[i];
    }
  }
  return th;
}

/* gx (first nx inputs) = d out/d x ^T g_out, by a reverse sweep through the stored net. */
INLINE void mlp_reverse(int layers, const int* w, const real** Ws, const real* d,
                        const real* g_out, real* gx, int nx) {
  real g[MAXW], v[MAXW];
  memcpy(g, g_out, sizeof(real) * w[layers]);
#pragma GCC unroll 16
  for (int l = layers - 1; l >= 0; --l) {
    if (l == 0) {
      matTvec(Ws[0], g, gx, w[1], nx);
      return;
    }
    matTvec(Ws[l], g, v, w[l + 1], w[l]);
    const real* dl = d + (l - 1) * MAXW;
    for (int i = 0; i < w[l]; ++i) g[i] = v[i] * dl[i];
  }
}

int KERNEL(const real** arg, real** res, casadi_int* iw, real* w, int mem) {
  (void)iw; (void)w; (void)mem;
  real q[NQ], qd[NQ], z[NZ];
  /* CasADi passes NULL for an input that is structurally zero. */
  for (int k = 0; k < NQ; ++k) {
    q[k] = arg[0] ? arg[0][k] : 0.0;
    qd[k] = arg[1] ? arg[1][k] : 0.0;
  }
  for (int k = 0; k < NZ; ++k) z[k] = arg[2] ? arg[2][k] : 0.0;
  const real* th = arg[3];
  if (!th) return 1;
  real x[NIN], xd[2 * NQ], sq[NQ], cq[NQ];
  for (int k = 0; k < NQ; ++k) {
    sq[k] = sin(q[k]); cq[k] = cos(q[k]);
    x[k] = cq[k]; x[NQ + k] = sq[k];
    xd[k] = -sq[k] * qd[k]; xd[NQ + k] = cq[k] * qd[k];
  }
  for (int k = 0; k < NZ; ++k) x[2 * NQ + k] = z[k];

  const real* Wi[MAXL]; const real* Wp[MAXL];
  real di[MAXL * MAXW], dp[MAXL * MAXW], raw[NL], rawd[NL], v, vd;
  th = mlp(th, NI_LAYERS, NI_W, NI_ACT, x, xd, 2 * NQ, Wi, di, raw, rawd);
  th = mlp(th, NP_LAYERS, NP_W, NP_ACT, x, 0, 0, Wp, dp, &v, &vd);
  const real scale = th[0];

  real L[NQ][NQ], Ld[NQ][NQ], sg[NQ];
  memset(L, 0, sizeof L); memset(Ld, 0, sizeof Ld);
  for (int k = 0; k < NL; ++k) {
    const int i = TR[k], j = TC[k];
    if (k < NQ) {
      sg[k] = sigmoid(raw[k]);
      L[i][j] = softplus(raw[k]) + EPS;
      Ld[i][j] = sg[k] * rawd[k];
    } else {
      L[i][j] = raw[k];
      Ld[i][j] = rawd[k];
    }
  }
  real y[NQ], yd[NQ];  /* y = L^T qd, yd = Ld^T qd */
  for (int j = 0; j < NQ; ++j) {
    real s = 0.0, sd = 0.0;
    for (int i = j; i < NQ; ++i) { s += L[i][j] * qd[i]; sd += Ld[i][j] * qd[i]; }
    y[j] = s; yd[j] = sd;
  }
  if (res[0]) {
    for (int i = 0; i < NQ; ++i)
      for (int j = 0; j <= i; ++j) {
        real s = 0.0;
        for (int k = 0; k <= j; ++k) s += L[i][k] * L[j][k];
        res[0][i + j * NQ] = s;
        res[0][j + i * NQ] = s;
      }
  }
  if (!res[1]) return 0;
  real n[NQ];
  for (int i = 0; i < NQ; ++i) {  /* Hd qd = Ld y + L yd */
    real s = 0.0;
    for (int k = 0; k <= i; ++k) s += Ld[i][k] * y[k] + L[i][k] * yd[k];
    n[i] = s;
  }
  real gr[NL], gx[2 * NQ];  /* adjoint of |y|^2 / 2 on raw: dL_ij = y_j qd_i */
  for (int k = 0; k < NL; ++k) {
    const real g = y[TC[k]] * qd[TR[k]];
    gr[k] = k < NQ ? g * sg[k] : g;
  }
  mlp_reverse(NI_LAYERS, NI_W, Wi, di, gr, gx, 2 * NQ);
  for (int k = 0; k < NQ; ++k) n[k] -= -sq[k] * gx[k] + cq[k] * gx[NQ + k];
  mlp_reverse(NP_LAYERS, NP_W, Wp, dp, &scale, gx, 2 * NQ);
  for (int k = 0; k < NQ; ++k) res[1][k] = n[k] + (-sq[k] * gx[k] + cq[k] * gx[NQ + k]);
  return 0;
}

casadi_int KERNEL_n_in(void) { return 4; }
casadi_int KERNEL_n_out(void) { return 2; }
const char* KERNEL_name_in(casadi_int i) {
  static const char* names[] = {"q", "qd", "z", "theta"};
  return (i >= 0 && i < 4) ? names[i] : 0;
}
const char* KERNEL_name_out(casadi_int i) {
  static const char* names[] = {"H", "n"};
  return (i >= 0 && i < 2) ? names[i] : 0;
}
const casadi_int* KERNEL_sparsity_in(casadi_int i) {
  switch (i) { case 0: return SP_in0; case 1: return SP_in1; case 2: return SP_in2;
               case 3: return SP_in3; default: return 0; }
}
const casadi_int* KERNEL_sparsity_out(casadi_int i) {
  switch (i) { case 0: return SP_out0; case 1: return SP_out1; default: return 0; }
}
int KERNEL_work(casadi_int* sz_arg, casadi_int* sz_res, casadi_int* sz_iw, casadi_int* sz_w) {
  if (sz_arg) *sz_arg = 4;
  if (sz_res) *sz_res = 2;
  if (sz_iw) *sz_iw = 0;
  if (sz_w) *sz_w = 0;
  return 0;
}

/* ---- The Jacobian J~ = d(H~ a + c~ + g~)/d(q, qd), exact (forward-over-forward and
   forward-over-reverse in the NQ directions of q). ---- */

/* Y[:, m] = W[:, :n_in] B[:, m] for m < NQ (B column-major, leading dimension n_in). */
INLINE void matmat(const real* W, const real* B, real* Y, int n_out, int n_in) {
#pragma GCC unroll 8
  for (int m = 0; m < NQ; ++m) matvec(W, B + m * n_in, Y + m * n_out, n_out, n_in, 0);
}

/* Y[:, m] = W[:, :n_in]^T G[:, m] for m < NQ (G leading dimension n_out). */
INLINE void matTmat(const real* W, const real* G, real* Y, int n_out, int n_in) {
#pragma GCC unroll 8
  for (int m = 0; m < NQ; ++m) matTvec(W, G + m * n_out, Y + m * n_in, n_out, n_in);
}

static inline real act_d2(real h, real d, int act) {  /* second derivative from h, d */
  return act == 0 ? -2.0 * h * d : d * (1.0 - d);
}

/* Forward pass with the q-Jacobians: X1 = dx/dq (2NQ, NQ) (x's other rows do not depend
   on q). With xd (the qd-tangent of x, 2NQ) and XD1 = d xd/dq: also the tangent and its
   q-Jacobian. Per hidden layer l stores d, e (act', act'') at D, E + l*MAXW and
   A = da/dq at AQ + l*MAXW*NQ. */
INLINE const real* mlp_jac(const real* th, int layers, const int* w, int act, const real* x,
                           const real* X1, const real* xd, const real* XD1, const real** Ws,
                           real* D, real* E, real* AQ, real* out, real* OUTQ, real* outd,
                           real* OUTDQ) {
  real h[MAXW], a[MAXW], HQ[MAXW * NQ], t[MAXW], ta[MAXW], TQ[MAXW * NQ], TAQ[MAXW * NQ];
  memcpy(h, x, sizeof(real) * w[0]);
#pragma GCC unroll 16
  for (int l = 0; l < layers; ++l) {
    const int n_in = w[l], n_out = w[l + 1];
    const real* W = th;
    const real* b = th + (long)n_in * n_out;
    Ws[l] = W;
    th = b + n_out;
    const int last = (l == layers - 1);
    real* A = last ? OUTQ : AQ + l * MAXW * NQ;
    matvec(W, h, last ? out : a, n_out, n_in, b);
    if (l == 0) matmat(W, X1, A, n_out, 2 * NQ);
    else matmat(W, HQ, A, n_out, n_in);
    if (xd) {
      if (l == 0) {
        matvec(W, xd, last ? outd : ta, n_out, 2 * NQ, 0);
        matmat(W, XD1, last ? OUTDQ : TAQ, n_out, 2 * NQ);
      } else {
        matvec(W, t, last ? outd : ta, n_out, n_in, 0);
        matmat(W, TQ, last ? OUTDQ : TAQ, n_out, n_in);
      }
    }
    if (last) break;
    real* dl = D + l * MAXW;
    real* el = E + l * MAXW;
    for (int i = 0; i < n_out; ++i) {
      if (act == 0) {
        h[i] = tanh(a[i]);
        dl[i] = 1.0 - h[i] * h[i];
      } else {
        h[i] = softplus(a[i]);
        dl[i] = sigmoid(a[i]);
      }
      el[i] = act_d2(h[i], dl[i], act);
    }
    for (int m = 0; m < NQ; ++m)
      for (int i = 0; i < n_out; ++i) HQ[i + m * n_out] = dl[i] * A[i + m * n_out];
    if (xd) {
      for (int i = 0; i < n_out; ++i) t[i] = dl[i] * ta[i];
      for (int m = 0; m < NQ; ++m)
        for (int i = 0; i < n_out; ++i)
          TQ[i + m * n_out] = el[i] * ta[i] * A[i + m * n_out] + dl[i] * TAQ[i + m * n_out];
    }
  }
  return th;
}

/* Reverse sweep from the output adjoint gout (and its q-Jacobian GOUT, or 0) to gx (2NQ)
   and GX = d gx/dq (2NQ, NQ). */
INLINE void mlp_reverse_jac(int layers, const int* w, const real** Ws, const real* D,
                            const real* E, const real* AQ, const real* gout,
                            const real* GOUT, real* gx, real* GX) {
  real g[MAXW], G[MAXW * NQ], ga[MAXW], GA[MAXW * NQ];
  const int n_last = w[layers];
  if (layers == 1) {
    matTvec(Ws[0], gout, gx, n_last, 2 * NQ);
    if (GOUT) matTmat(Ws[0], GOUT, GX, n_last, 2 * NQ);
    else memset(GX, 0, sizeof(real) * 2 * NQ * NQ);
    return;
  }
  matTvec(Ws[layers - 1], gout, g, n_last, w[layers - 1]);
  if (GOUT) matTmat(Ws[layers - 1], GOUT, G, n_last, w[layers - 1]);
  else memset(G, 0, sizeof(real) * w[layers - 1] * NQ);
#pragma GCC unroll 16
  for (int l = layers - 2; l >= 0; --l) {  /* hidden layer l: w[l] -> w[l+1] */
    const int n = w[l + 1];
    const real* dl = D + l * MAXW;
    const real* el = E + l * MAXW;
    const real* A = AQ + l * MAXW * NQ;
    for (int i = 0; i < n; ++i) ga[i] = g[i] * dl[i];
    for (int m = 0; m < NQ; ++m)
      for (int i = 0; i < n; ++i)
        GA[i + m * n] = G[i + m * n] * dl[i] + g[i] * el[i] * A[i + m * n];
    if (l == 0) {
      matTvec(Ws[0], ga, gx, n, 2 * NQ);
      matTmat(Ws[0], GA, GX, n, 2 * NQ);
      return;
    }
    matTvec(Ws[l], ga, g, n, w[l]);
    matTmat(Ws[l], GA, G, n, w[l]);
  }
}

/* Chain rule from d/dx (first 2NQ inputs) to d/dq: out[k] = -sin q_k gx_k + cos q_k
   gx_{NQ+k}, and its q-Jacobian (the second term: x's own second derivative). */
INLINE void x_to_q(const real* sq, const real* cq, const real* gx, const real* GX, real* gq,
                   real* GQ) {
  for (int k = 0; k < NQ; ++k) gq[k] = -sq[k] * gx[k] + cq[k] * gx[NQ + k];
  for (int m = 0; m < NQ; ++m)
    for (int k = 0; k < NQ; ++k)
      GQ[k + m * NQ] = -sq[k] * GX[k + m * 2 * NQ] + cq[k] * GX[NQ + k + m * 2 * NQ];
  for (int k = 0; k < NQ; ++k) GQ[k + k * NQ] += -cq[k] * gx[k] - sq[k] * gx[NQ + k];
}

int KERNEL_jac(const real** arg, real** res, casadi_int* iw, real* w, int mem) {
  (void)iw; (void)w; (void)mem;
  real q[NQ], qd[NQ], av[NQ], z[NZ];
  for (int k = 0; k < NQ; ++k) {
    q[k] = arg[0] ? arg[0][k] : 0.0;
    qd[k] = arg[1] ? arg[1][k] : 0.0;
    av[k] = arg[2] ? arg[2][k] : 0.0;
  }
  for (int k = 0; k < NZ; ++k) z[k] = arg[3] ? arg[3][k] : 0.0;
  const real* th = arg[4];
  if (!th) return 1;
  if (!res[0]) return 0;
  real x[NIN], xd[2 * NQ], sq[NQ], cq[NQ];
  real X1[2 * NQ * NQ], XD1[2 * NQ * NQ];
  memset(X1, 0, sizeof X1); memset(XD1, 0, sizeof XD1);
  for (int k = 0; k < NQ; ++k) {
    sq[k] = sin(q[k]); cq[k] = cos(q[k]);
    x[k] = cq[k]; x[NQ + k] = sq[k];
    xd[k] = -sq[k] * qd[k]; xd[NQ + k] = cq[k] * qd[k];
    X1[k + k * 2 * NQ] = -sq[k]; X1[NQ + k + k * 2 * NQ] = cq[k];
    XD1[k + k * 2 * NQ] = -cq[k] * qd[k]; XD1[NQ + k + k * 2 * NQ] = -sq[k] * qd[k];
  }
  for (int k = 0; k < NZ; ++k) x[2 * NQ + k] = z[k];

  const real* Wi[MAXL]; const real* Wp[MAXL];
  real Di[MAXL * MAXW], Ei[MAXL * MAXW], Ai[MAXL * MAXW * NQ];
  real Dp[MAXL * MAXW], Ep[MAXL * MAXW], Ap[MAXL * MAXW * NQ];
  real raw[NL], R[NL * NQ], rawd[NL], RD[NL * NQ], v, VQ[NQ];
  th = mlp_jac(th, NI_LAYERS, NI_W, NI_ACT, x, X1, xd, XD1, Wi, Di, Ei, Ai, raw, R, rawd, RD);
  th = mlp_jac(th, NP_LAYERS, NP_W, NP_ACT, x, X1, 0, 0, Wp, Dp, Ep, Ap, &v, VQ, 0, 0);
  const real scale = th[0];

  /* L, Ld = dL/dt and their q-derivatives LQ[m], LDQ[m] (row-major NQ x NQ each). */
  real L[NQ * NQ], LD[NQ * NQ], LQ[NQ][NQ * NQ], LDQ[NQ][NQ * NQ], sg[NQ], sg1[NQ];
  memset(L, 0, sizeof L); memset(LD, 0, sizeof LD); memset(LQ, 0, sizeof LQ);
  memset(LDQ, 0, sizeof LDQ);
  for (int k = 0; k < NL; ++k) {
    const int ij = TR[k] * NQ + TC[k];
    if (k < NQ) {
      const real s = sigmoid(raw[k]), s1 = s * (1.0 - s);
      sg[k] = s; sg1[k] = s1;
      L[ij] = softplus(raw[k]) + EPS;
      LD[ij] = s * rawd[k];
      for (int m = 0; m < NQ; ++m) {
        LQ[m][ij] = s * R[k + m * NL];
        LDQ[m][ij] = s1 * R[k + m * NL] * rawd[k] + s * RD[k + m * NL];
      }
    } else {
      L[ij] = raw[k];
      LD[ij] = rawd[k];
      for (int m = 0; m < NQ; ++m) {
        LQ[m][ij] = R[k + m * NL];
        LDQ[m][ij] = RD[k + m * NL];
      }
    }
  }
  /* u = M^T v for lower-triangular row-major M; r = M u. */
#define LT_T(Mx, vin, uout) for (int j = 0; j < NQ; ++j) { real s_ = 0.0; \
    for (int i = j; i < NQ; ++i) s_ += (Mx)[i * NQ + j] * (vin)[i]; (uout)[j] = s_; }
#define LT_N(Mx, vin, acc) for (int i = 0; i < NQ; ++i) { real s_ = 0.0; \
    for (int j = 0; j <= i; ++j) s_ += (Mx)[i * NQ + j] * (vin)[j]; (acc)[i] += s_; }
  real y[NQ], yd[NQ], La[NQ], yq[NQ][NQ], ydq[NQ][NQ], laq[NQ][NQ];
  LT_T(L, qd, y); LT_T(LD, qd, yd); LT_T(L, av, La);
  for (int m = 0; m < NQ; ++m) { LT_T(LQ[m], qd, yq[m]); LT_T(LDQ[m], qd, ydq[m]);
                                 LT_T(LQ[m], av, laq[m]); }
  real* J = res[0];  /* (NQ, 2NQ) column-major: columns m < NQ d/dq_m, then d/dqd_m */
  memset(J, 0, sizeof(real) * 2 * NQ * NQ);
  for (int m = 0; m < NQ; ++m) {
    real* col = J + m * NQ;  /* d(H a)/dq_m + d(Hd qd)/dq_m */
    LT_N(LQ[m], La, col); LT_N(L, laq[m], col);
    LT_N(LDQ[m], y, col); LT_N(LD, yq[m], col); LT_N(LQ[m], yd, col); LT_N(L, ydq[m], col);
  }
  /* d c~/d qd = Hd + M - M^T, M[:, m] = H_m qd = LQ[m] y + L yq[m]; Hd = LD L^T + L LD^T. */
  real Mm[NQ * NQ];
  memset(Mm, 0, sizeof Mm);
  for (int m = 0; m < NQ; ++m) { LT_N(LQ[m], y, (Mm + m * NQ)); LT_N(L, yq[m], (Mm + m * NQ)); }
  for (int i = 0; i < NQ; ++i)
    for (int j = 0; j < NQ; ++j) {
      real hd = 0.0;
      for (int k = 0; k < NQ; ++k)
        hd += LD[i * NQ + k] * L[j * NQ + k] + L[i * NQ + k] * LD[j * NQ + k];
      J[i + (NQ + j) * NQ] = hd + Mm[i + j * NQ] - Mm[j + i * NQ];
    }
  /* - Hessian of phi = |y|^2 / 2 (forward-over-reverse through the inertia net). */
  real gr[NL], GR[NL * NQ], gx[2 * NQ], GX[2 * NQ * NQ], gq[NQ], GQ[NQ * NQ];
  for (int k = 0; k < NL; ++k) {
    const int i = TR[k], j = TC[k];
    const real g = y[j] * qd[i];
    gr[k] = k < NQ ? g * sg[k] : g;
    for (int m = 0; m < NQ; ++m) {
      const real gm = yq[m][j] * qd[i];
      GR[k + m * NL] = k < NQ ? gm * sg[k] + g * sg1[k] * R[k + m * NL] : gm;
    }
  }
  mlp_reverse_jac(NI_LAYERS, NI_W, Wi, Di, Ei, Ai, gr, GR, gx, GX);
  x_to_q(sq, cq, gx, GX, gq, GQ);
  for (int i = 0; i < NQ * NQ; ++i) J[i] -= GQ[i];
  /* + Hessian of V~ (the potential net, output adjoint = scale). */
  mlp_reverse_jac(NP_LAYERS, NP_W, Wp, Dp, Ep, Ap, &scale, 0, gx, GX);
  x_to_q(sq, cq, gx, GX, gq, GQ);
  for (int i = 0; i < NQ * NQ; ++i) J[i] += GQ[i];
#undef LT_T
#undef LT_N
  return 0;
}

casadi_int KERNEL_jac_n_in(void) { return 5; }
casadi_int KERNEL_jac_n_out(void) { return 1; }
const char* KERNEL_jac_name_in(casadi_int i) {
  static const char* names[] = {"q", "qd", "a", "z", "theta"};
  return (i >= 0 && i < 5) ? names[i] : 0;
}
const char* KERNEL_jac_name_out(casadi_int i) { return i == 0 ? "J" : 0; }
const casadi_int* KERNEL_jac_sparsity_in(casadi_int i) {
  switch (i) { case 0: case 1: case 2: return SP_in0; case 3: return SP_in2;
               case 4: return SP_in3; default: return 0; }
}
const casadi_int* KERNEL_jac_sparsity_out(casadi_int i) { return i == 0 ? SP_jac : 0; }
int KERNEL_jac_work(casadi_int* sz_arg, casadi_int* sz_res, casadi_int* sz_iw,
                    casadi_int* sz_w) {
  if (sz_arg) *sz_arg = 5;
  if (sz_res) *sz_res = 1;
  if (sz_iw) *sz_iw = 0;
  if (sz_w) *sz_w = 0;
  return 0;
}
"""


class DeLaNKernels(NamedTuple):
    """The compiled kernels of one architecture, as CasADi (external) Functions."""

    terms: ca.Function  # (q, qd, z, theta) -> (H~ (nq, nq), n~ = c~ + g~ (nq,))
    jacobian: ca.Function  # (q, qd, a, z, theta) -> J~ (nq, 2 nq)


def load_kernel(arch: DeLaNArchitecture, options: BuildOptions) -> tuple[DeLaNKernels, str]:
    """The kernels of ``arch`` as CasADi Functions (compiled once into the cache) and their
    C source (to link into a library that calls them): the terms
    ``(q, qd, z, theta) -> (H~, n~)`` and the Jacobian
    ``(q, qd, a, z, theta) -> J~ = ∂(H~ a + c~ + g~)/∂(q, qd)`` (nq, 2 nq).

    Raises:
        ConfigError: unsupported architecture.
        CompilationError: the compiler failed.
    """
    source = kernel_source(arch)
    name = kernel_name(arch)
    lib: Path = compile_c_library(name, source, options)
    kernels = DeLaNKernels(ca.external(name, str(lib)), ca.external(name + "_jac", str(lib)))
    return kernels, source
