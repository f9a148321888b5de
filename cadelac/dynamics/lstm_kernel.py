"""Fused CPU kernel for the history encoder's stacked LSTM: forward and BPTT in one C call.

The encoder needs only the top layer's last hidden state,

    a_t = W_l [x_t; h_{t-1}] + b_l           (gates i, f, g, o; PyTorch's order)
    c_t = sig(a_f) c_{t-1} + sig(a_i) tanh(a_g),   h_t = sig(a_o) tanh(c_t)

and its layers are tiny (10 units), so a general LSTM spends its time in per-step dispatch
and in matrix products far too small for BLAS. The C kernel
(``cadelac/codegen/c/lstm_kernel.c``) puts V sequences of the batch in the SIMD lanes
instead (V = 16 floats or 8 doubles) and runs every layer and step of a tile in registers
and L1, on torch's own OpenMP threads over the tiles. Compiled once per size, dtype and CPU
into the cache directory (:func:`cadelac.codegen.build.compile_c_library`, like the MPC's
libraries), loaded with ctypes.

It is a drop-in for ``nn.LSTM`` in training: it reads the module's own parameter tensors
(the checkpoint format does not change) and returns their gradients through autograd. It
takes the raw (B, T, NI) batch and the encoder's input statistics and normalises each tile
as it moves it into the lanes, so torch makes neither a normalised nor a transposed copy. Measured
(``bench/bench_train.py``) and tested in float64 against ``nn.LSTM``'s values and gradients.
Where it does not apply (CUDA, other dtypes, projections, dropout, a compiler missing) the
encoder uses ``nn.LSTM``.
"""

from __future__ import annotations

import ctypes
import functools
import threading
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor, nn
from torch.autograd.function import once_differentiable

from cadelac.codegen.build import BuildOptions, compile_c_library
from cadelac.codegen.templates import source_path
from cadelac.errors import CadelacError

#: The kernel's C source (shipped with :mod:`cadelac.codegen`).
_SOURCE = source_path("lstm_kernel.c")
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
        lib.lstm_forward.argtypes = [i, p, p, p, p, p, p, i]
        lib.lstm_backward.argtypes = [i, p, p, p, p, p, p, p, p, i]
        lib.lstm_forward.restype = lib.lstm_backward.restype = i
        sizes = (ctypes.c_int * 8)()
        lib.lstm_sizes(sizes)
        self.tile_cache = sizes[6]
        self.dtype = torch.float64 if shape.double else torch.float32
        if sizes[7] != self.dtype.itemsize:
            raise CadelacError(f"LSTM kernel built for {sizes[7]}-byte reals, want {self.dtype}")
        self._lib = lib
        # Reused state buffers: spares a fresh 21 MB tensor (the paper's batch) and its page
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

    @staticmethod
    def _pointers(tensors: Sequence[Tensor]) -> ctypes.Array[ctypes.c_void_p]:
        return (ctypes.c_void_p * len(tensors))(*(t.data_ptr() for t in tensors))

    def forward(
        self, x: Tensor, params: Sequence[Tensor], norm: Normalisation, threads: int
    ) -> tuple[Tensor, Tensor]:
        """Top layer's last hidden state (B, NH) of the sequences x (B, T, NI), normalised
        by ``norm``, and the cache for backward. All tensors contiguous; ``params`` are the
        LSTM's own (per layer: weight_ih, weight_hh, bias_ih, bias_hh)."""
        batch = x.shape[0]
        cache = self.acquire_cache(-(-batch // self.shape.lanes), x)
        hout = x.new_empty(batch, self.shape.hidden)
        rc = self._lib.lstm_forward(
            batch,
            self._pointers(params),
            *norm.pointers(),
            x.data_ptr(),
            cache.data_ptr(),
            hout.data_ptr(),
            threads,
        )
        if rc != 0:
            raise MemoryError("LSTM kernel: out of memory for the packed weights")
        return hout, cache

    def backward(
        self,
        x: Tensor,
        params: Sequence[Tensor],
        norm: Normalisation,
        cache: Tensor,
        dh: Tensor,
        need_dx: bool,
        threads: int,
    ) -> tuple[list[Tensor], Tensor | None]:
        """Gradients of ``params`` and, if asked, of the raw input x (B, T, NI)."""
        grads = [torch.empty_like(p) for p in params]
        dx = torch.empty_like(x) if need_dx else None
        rc = self._lib.lstm_backward(
            x.shape[0],
            self._pointers(params),
            *norm.pointers(),
            x.data_ptr(),
            cache.data_ptr(),
            dh.data_ptr(),
            self._pointers(grads),
            dx.data_ptr() if dx is not None else None,
            threads,
        )
        if rc != 0:
            raise MemoryError("LSTM kernel: out of memory for the backward pass's scratch")
        return grads, dx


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


@dataclass(frozen=True)
class Normalisation:
    """Per-feature input statistics, ``x' = (x - mean) / std`` with ``mean``, ``std`` (NI,)
    contiguous in the kernel's dtype, applied inside the kernel as it moves a tile into the
    lanes. None for either means no shift / no scaling."""

    mean: Tensor | None = None
    std: Tensor | None = None

    @staticmethod
    def of(mean: Tensor | None, std: Tensor | None, like: Tensor) -> Normalisation:
        def conv(t: Tensor | None) -> Tensor | None:
            if t is None:
                return None
            if t.numel() != like.shape[-1]:  # the kernel reads exactly NI values
                raise ValueError(f"{t.numel()} statistics for {like.shape[-1]} input features")
            return t.detach().reshape(-1).to(like.dtype).contiguous()

        return Normalisation(conv(mean), conv(std))

    def pointers(self) -> tuple[int | None, int | None]:
        mean, std = self.mean, self.std
        return (
            None if mean is None else mean.data_ptr(),
            None if std is None else std.data_ptr(),
        )


class _FusedLSTMLast(torch.autograd.Function):
    @staticmethod
    def forward(
        ctx: Any, x: Tensor, kernel: FusedLSTMKernel, norm: Normalisation, *params: Tensor
    ) -> Tensor:
        threads = torch.get_num_threads()
        hout, cache = kernel.forward(x, params, norm, threads)
        ctx.kernel, ctx.x, ctx.norm = kernel, x, norm
        ctx.lease, ctx.threads = _Lease(kernel, cache), threads
        ctx.save_for_backward(*params)
        return hout

    @staticmethod
    @once_differentiable
    def backward(ctx: Any, dh: Tensor) -> tuple[Tensor | None, ...]:
        kernel: FusedLSTMKernel = ctx.kernel
        grads, dx = kernel.backward(
            ctx.x,
            ctx.saved_tensors,
            ctx.norm,
            ctx.lease.buffer,
            dh.contiguous(),
            ctx.needs_input_grad[0],
            ctx.threads,
        )
        return (dx, None, None, *grads)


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


def lstm_last_output(
    lstm: nn.LSTM, x: Tensor, mean: Tensor | None = None, std: Tensor | None = None
) -> Tensor | None:
    """``lstm((x - mean) / std)[0][:, -1]`` (B, hidden) by the fused kernel (no
    normalisation where ``mean``/``std`` are None), or None where it does not apply (the
    caller then runs ``lstm`` itself). A compiler failure warns once and disables it.
    Gradients flow to ``x`` and to the LSTM's parameters, not to the statistics."""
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
    x = x.contiguous()
    norm = Normalisation.of(mean, std, x)
    params = [
        getattr(lstm, f"{name}_l{layer}").contiguous()
        for layer in range(lstm.num_layers)
        for name in ("weight_ih", "weight_hh", "bias_ih", "bias_hh")
    ]
    if torch.is_grad_enabled() and (x.requires_grad or any(p.requires_grad for p in params)):
        out: Tensor = _FusedLSTMLast.apply(x, kernel, norm, *params)
        return out
    # No graph (validation, inference): the forward state is not needed afterwards.
    hout, cache = kernel.forward(x, params, norm, torch.get_num_threads())
    kernel.release_cache(cache)
    return hout
