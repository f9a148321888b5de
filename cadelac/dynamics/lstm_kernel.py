"""Fused CPU kernel for the history encoder's stacked LSTM: forward and BPTT in one C call.

The encoder needs only the top layer's last hidden state,

    a_t = W_l [x_t; h_{t-1}] + b_l           (gates i, f, g, o; PyTorch's order)
    c_t = sig(a_f) c_{t-1} + sig(a_i) tanh(a_g),   h_t = sig(a_o) tanh(c_t)

and its layers are tiny (10 units), so a general LSTM spends its time in per-step dispatch
and in matrix products far too small for BLAS. ``lstm_kernel.c`` puts V sequences of the
batch in the SIMD lanes instead (V = 16 floats or 8 doubles) and runs every layer and step
of a tile in registers and L1, on torch's own OpenMP threads over the tiles. Compiled once
per size, dtype and CPU into the cache directory (like the MPC's libraries), loaded with
ctypes.

It is a drop-in for ``nn.LSTM`` in training: it reads the module's own parameters (the
checkpoint format does not change) and returns their gradients through autograd. Measured
(``bench/bench_train.py``) and tested in float64 against ``nn.LSTM``'s values and gradients.
Where it does not apply (CUDA, other dtypes, projections, dropout, a compiler missing) the
encoder uses ``nn.LSTM``.
"""

from __future__ import annotations

import ctypes
import functools
import threading
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from torch import Tensor, nn
from torch.autograd.function import once_differentiable

from cadelac.errors import CadelacError

_SOURCE = Path(__file__).with_name("lstm_kernel.c")
#: Bytes per SIMD tile: one 512-bit vector (AVX-512), two AVX2 ones.
_TILE_BYTES = 64
_FLAGS = ("-O3", "-march=native", "-fopenmp")


@dataclass(frozen=True)
class LSTMShape:
    """Sizes a kernel is compiled for."""

    steps: int
    inputs: int
    hidden: int
    layers: int
    double: bool

    @property
    def lanes(self) -> int:
        return _TILE_BYTES // (8 if self.double else 4)


class FusedLSTMKernel:
    """One compiled kernel (a size and a dtype); thread-safe, stateless between calls."""

    def __init__(self, shape: LSTMShape) -> None:
        from cadelac.control.compiled import BuildOptions, compile_c_library

        self.shape = shape
        defines = (
            f"#define T {shape.steps}\n#define NI {shape.inputs}\n#define NH {shape.hidden}\n"
            f"#define NL {shape.layers}\n#define V {shape.lanes}\n"
            f"#define REAL_DOUBLE {int(shape.double)}\n"
        )
        lib_path = compile_c_library(
            "lstm_kernel", defines + _SOURCE.read_text(), BuildOptions(flags=_FLAGS)
        )
        lib = ctypes.CDLL(str(lib_path))
        p, i = ctypes.c_void_p, ctypes.c_int
        lib.lstm_forward.argtypes = [i, p, p, p, p, i]
        lib.lstm_backward.argtypes = [i, p, p, p, p, p, p, i]
        lib.lstm_forward.restype = lib.lstm_backward.restype = i
        sizes = (ctypes.c_int * 8)()
        lib.lstm_sizes(sizes)
        self.n_weights, self.tile_cache = sizes[5], sizes[6]
        self.dtype = torch.float64 if shape.double else torch.float32
        if sizes[7] != self.dtype.itemsize:
            raise CadelacError(f"LSTM kernel built for {sizes[7]}-byte reals, want {self.dtype}")
        self._lib = lib
        # Reused state buffers: spares a fresh 18 MB tensor (the paper's batch) and its page
        # faults every step. A large validation batch's buffer is kept and sliced as well.
        self._pool: list[Tensor] = []
        self._pool_lock = threading.Lock()

    def acquire_cache(self, ntiles: int, like: Tensor) -> Tensor:
        """A buffer for ``ntiles`` tiles' forward state, from the pool when one fits."""
        need = ntiles * self.tile_cache
        with self._pool_lock:
            for k, buf in enumerate(self._pool):
                if buf.numel() >= need and buf.dtype == like.dtype:
                    return self._pool.pop(k)[:need]
        return like.new_empty(need)

    def release_cache(self, cache: Tensor) -> None:
        """Give a buffer back once nothing will read it again (at most two are kept: a
        training step's graph and the next step's, built before the first is dropped)."""
        base = cache._base if cache._base is not None else cache
        with self._pool_lock:
            self._pool.append(base)
            self._pool.sort(key=Tensor.numel, reverse=True)
            del self._pool[2:]

    def to_tiles(self, x: Tensor) -> Tensor:
        """(B, ...) → zero-padded tiles (ceil(B / V), ..., V): the sequences in the last axis."""
        V = self.shape.lanes
        B = x.shape[0]
        ntiles = -(-B // V)
        if ntiles * V != B:
            x = torch.cat((x, x.new_zeros(ntiles * V - B, *x.shape[1:])))
        x = x.reshape(ntiles, V, *x.shape[1:])
        return x.permute(0, *range(2, x.dim()), 1).contiguous()

    @staticmethod
    def from_tiles(xt: Tensor, batch: int) -> Tensor:
        """Inverse of :meth:`to_tiles`: (ntiles, ..., V) → (batch, ...)."""
        x = xt.permute(0, xt.dim() - 1, *range(1, xt.dim() - 1))
        return x.reshape(-1, *xt.shape[1:-1])[:batch]

    def forward(self, xt: Tensor, w: Tensor, threads: int) -> tuple[Tensor, Tensor]:
        """Top layer's last hidden state in tiles (B / V, NH, V) and the cache for backward."""
        ntiles = xt.shape[0]
        cache = self.acquire_cache(ntiles, xt)
        hout = xt.new_empty(ntiles, self.shape.hidden, self.shape.lanes)
        self._lib.lstm_forward(
            ntiles, w.data_ptr(), xt.data_ptr(), cache.data_ptr(), hout.data_ptr(), threads
        )
        return hout, cache

    def backward(
        self, xt: Tensor, w: Tensor, cache: Tensor, dhout: Tensor, need_dx: bool, threads: int
    ) -> tuple[Tensor, Tensor | None]:
        """Gradients of the flat weights (n_weights,) and, if asked, of the input tiles."""
        dw = w.new_empty(self.n_weights)
        dxt = torch.empty_like(xt) if need_dx else None
        rc = self._lib.lstm_backward(
            xt.shape[0],
            w.data_ptr(),
            xt.data_ptr(),
            cache.data_ptr(),
            dhout.data_ptr(),
            dw.data_ptr(),
            dxt.data_ptr() if dxt is not None else None,
            threads,
        )
        if rc != 0:
            raise MemoryError("LSTM kernel: out of memory for the backward pass's scratch")
        return dw, dxt


@functools.cache
def kernel_for(shape: LSTMShape) -> FusedLSTMKernel:
    return FusedLSTMKernel(shape)


class _Lease:
    """Holds a pooled cache buffer for as long as the autograd graph that needs it lives
    (it is an attribute of the graph node), then gives it back to the kernel's pool."""

    def __init__(self, kernel: FusedLSTMKernel, buffer: Tensor) -> None:
        self.kernel, self.buffer = kernel, buffer

    def __del__(self) -> None:
        self.kernel.release_cache(self.buffer)


class _FusedLSTMLast(torch.autograd.Function):
    @staticmethod
    def forward(ctx: Any, x: Tensor, w: Tensor, kernel: FusedLSTMKernel) -> Tensor:
        threads = torch.get_num_threads()
        xt = kernel.to_tiles(x.contiguous())
        hout, cache = kernel.forward(xt, w.contiguous(), threads)
        ctx.kernel, ctx.xt, ctx.lease = kernel, xt, _Lease(kernel, cache)
        ctx.batch, ctx.threads = x.shape[0], threads
        ctx.save_for_backward(w)
        return kernel.from_tiles(hout, x.shape[0])

    @staticmethod
    @once_differentiable
    def backward(ctx: Any, dh: Tensor) -> tuple[Tensor | None, Tensor, None]:
        (w,) = ctx.saved_tensors
        kernel: FusedLSTMKernel = ctx.kernel
        dhout = kernel.to_tiles(dh)  # (B / V, NH, V)
        dw, dxt = kernel.backward(
            ctx.xt, w.contiguous(), ctx.lease.buffer, dhout, ctx.needs_input_grad[0], ctx.threads
        )
        dx = kernel.from_tiles(dxt, ctx.batch) if dxt is not None else None
        return dx, dw, None


def flat_weights(lstm: nn.LSTM) -> Tensor:
    """The kernel's weight vector from ``lstm``'s parameters (differentiable): per layer
    ``[W_ih W_hh]`` row-major, then ``b_ih + b_hh``."""
    parts = []
    for layer in range(lstm.num_layers):
        w_ih = getattr(lstm, f"weight_ih_l{layer}")
        w_hh = getattr(lstm, f"weight_hh_l{layer}")
        parts.append(torch.cat((w_ih, w_hh), dim=1).reshape(-1))
        parts.append(getattr(lstm, f"bias_ih_l{layer}") + getattr(lstm, f"bias_hh_l{layer}"))
    return torch.cat(parts)


def supported(lstm: nn.LSTM, x: Tensor) -> bool:
    """Whether the kernel computes exactly what ``lstm(x)[0][:, -1]`` would."""
    return (
        x.device.type == "cpu"
        and x.dtype in (torch.float32, torch.float64)
        and x.dim() == 3
        and lstm.batch_first
        and lstm.bias
        and not lstm.bidirectional
        and lstm.proj_size == 0
        and (lstm.dropout == 0.0 or not lstm.training)
        and all(p.dtype == x.dtype and p.device.type == "cpu" for p in lstm.parameters())
    )


_warned = False


def lstm_last_output(lstm: nn.LSTM, x: Tensor) -> Tensor | None:
    """``lstm(x)[0][:, -1]`` (B, hidden) by the fused kernel, or None where it does not apply
    (the caller then runs ``lstm`` itself). A compiler failure warns once and disables it."""
    global _warned
    if _warned or not supported(lstm, x):
        return None
    shape = LSTMShape(
        x.shape[1], x.shape[2], lstm.hidden_size, lstm.num_layers, x.dtype == torch.float64
    )
    try:
        kernel = kernel_for(shape)
    except (CadelacError, OSError) as err:
        _warned = True
        warnings.warn(
            f"fused LSTM kernel unavailable ({str(err).splitlines()[0]}); using nn.LSTM",
            RuntimeWarning,
            stacklevel=2,
        )
        return None
    w = flat_weights(lstm)
    if torch.is_grad_enabled() and (x.requires_grad or w.requires_grad):
        out: Tensor = _FusedLSTMLast.apply(x, w, kernel)
        return out
    # No graph (validation, inference): the forward state is not needed afterwards.
    xt = kernel.to_tiles(x.contiguous())
    hout, cache = kernel.forward(xt, w.detach().contiguous(), torch.get_num_threads())
    kernel.release_cache(cache)
    return kernel.from_tiles(hout, x.shape[0])
