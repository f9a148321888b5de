"""A stacked LSTM that returns only its last output, with a hand-written backward pass.

Why: the encoder runs 5 layers × 15 steps of a 10-unit LSTM on batches of 1024. On CPU,
``nn.LSTM``'s backward is generic autograd over ~75 cell graphs and dominated by per-op
overhead (≈ 35 ms per batch on 2 cores, the whole budget of an epoch in 15 s). Here the
forward keeps the gate activations, and the backward is the textbook BPTT recursion in a few
fused tensor ops per step; input projections and weight gradients of a layer are one matmul
over all steps. The parameters are those of an ``nn.LSTM`` (gate order i, f, g, o), so the
module keeps ``nn.LSTM``'s state-dict layout, runs cuDNN on CUDA and is tested against it.

Cell equations (per layer, time step t):
    [i, f, g, o] = [σ, σ, tanh, σ](W_ih x_t + b_ih + W_hh h_{t-1} + b_hh)
    c_t = f ⊙ c_{t-1} + i ⊙ g,    h_t = o ⊙ tanh(c_t)
"""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor, nn


def _gate_scale(hidden: int, like: Tensor) -> Tensor:
    # tanh(a) = 2 σ(2a) - 1: doubling the g-gate rows lets one sigmoid serve all four gates.
    s = torch.ones(4 * hidden, dtype=like.dtype, device=like.device)
    s[2 * hidden : 3 * hidden] = 2.0
    return s


class _LastOutputLSTM(torch.autograd.Function):
    """``h_T`` of the top layer for a time-major input (T, B, I). Weights per layer:
    ``(W_ih (4H, I_l), W_hh (4H, H), b (4H,))`` flattened as ``*weights``."""

    @staticmethod
    def forward(ctx: Any, x: Tensor, hidden: int, *weights: Tensor) -> Tensor:
        T, B, _ = x.shape
        H = hidden
        n_layers = len(weights) // 3
        scale = _gate_scale(H, x)
        saved: list[Tensor] = []
        inp = x
        for layer in range(n_layers):
            W_ih, W_hh, b = weights[3 * layer : 3 * layer + 3]
            W_ih_s, W_hh_s, b_s = W_ih * scale[:, None], W_hh * scale[:, None], b * scale
            proj = torch.addmm(b_s, inp.reshape(T * B, -1), W_ih_s.t()).view(T, B, 4 * H)
            hs = x.new_zeros(T + 1, B, H)  # hs[0] = h_{-1} = 0
            cs = x.new_zeros(T + 1, B, H)
            acts = torch.empty(T, B, 4 * H, dtype=x.dtype, device=x.device)
            W_hh_t = W_hh_s.t()
            for t in range(T):
                gates = torch.addmm(proj[t], hs[t], W_hh_t) if t else proj[t]
                a = torch.sigmoid(gates, out=acts[t])
                g = a[:, 2 * H : 3 * H].mul_(2.0).sub_(1.0)  # in place: acts holds tanh(g)
                c = torch.addcmul(a[:, :H] * g, a[:, H : 2 * H], cs[t], out=cs[t + 1])
                torch.mul(a[:, 3 * H :], torch.tanh(c), out=hs[t + 1])
            saved += [inp, hs, cs, acts]
            inp = hs[1:]
        ctx.hidden = H
        ctx.save_for_backward(*saved, *weights)
        return inp[-1].clone()

    @staticmethod
    def backward(ctx: Any, grad_out: Tensor) -> tuple[Tensor | None, ...]:
        H = ctx.hidden
        tensors = ctx.saved_tensors
        n_layers = len(tensors) // 7
        saved, weights = tensors[: 4 * n_layers], tensors[4 * n_layers :]
        grads: list[Tensor | None] = [None] * len(weights)
        d_out: Tensor | None = None  # gradient w.r.t. this layer's outputs h_0..h_{T-1}
        d_x: Tensor | None = None
        for layer in reversed(range(n_layers)):
            inp, hs, cs, acts = saved[4 * layer : 4 * layer + 4]
            W_ih, W_hh, _ = weights[3 * layer : 3 * layer + 3]
            T, B, _ = acts.shape
            # d act / d pre-activation for all steps at once: σ(1-σ), and 1 - tanh² for g.
            slope = acts * (1.0 - acts)
            g_all = acts[..., 2 * H : 3 * H]
            slope[..., 2 * H : 3 * H] = 1.0 - g_all * g_all
            tanh_c = torch.tanh(cs[1:])
            d_gates = torch.empty_like(acts)
            dh = grad_out if d_out is None else d_out[T - 1]
            dc = torch.zeros_like(dh)
            for t in reversed(range(T)):
                if t < T - 1:
                    dh = torch.mm(d_gates[t + 1], W_hh)
                    if d_out is not None:
                        dh = dh + d_out[t]
                a = acts[t]
                tc = tanh_c[t]
                o = a[:, 3 * H :]
                dc = torch.addcmul(dc, dh, o * (1.0 - tc * tc))
                dg = d_gates[t]
                torch.mul(dc, a[:, 2 * H : 3 * H], out=dg[:, :H])  # d i
                torch.mul(dc, cs[t], out=dg[:, H : 2 * H])  # d f
                torch.mul(dc, a[:, :H], out=dg[:, 2 * H : 3 * H])  # d g
                torch.mul(dh, tc, out=dg[:, 3 * H :])  # d o
                dg.mul_(slope[t])
                dc = dc * a[:, H : 2 * H]
            flat = d_gates.view(T * B, 4 * H)
            grads[3 * layer] = flat.t() @ inp.reshape(T * B, -1)
            grads[3 * layer + 1] = flat.t() @ hs[:-1].reshape(T * B, H)
            grads[3 * layer + 2] = flat.sum(0)
            if layer > 0 or ctx.needs_input_grad[0]:
                d_in = (flat @ W_ih).view(T, B, -1)
                if layer > 0:
                    d_out = d_in
                else:
                    d_x = d_in
        return (d_x, None, *grads)


def lstm_last_output(lstm: nn.LSTM, x: Tensor) -> Tensor:
    """Top-layer output at the last step, (B, H), for a batch-first input (B, T, I).

    Uses ``nn.LSTM`` itself (cuDNN) on CUDA and the hand-written BPTT elsewhere.
    """
    if lstm.bidirectional or lstm.proj_size or not lstm.batch_first or not lstm.bias:
        raise ValueError("lstm_last_output supports batch-first, biased, one-way LSTMs only")
    if x.is_cuda:
        seq, _ = lstm(x)
        return seq[:, -1]
    weights: list[Tensor] = []
    for layer in range(lstm.num_layers):
        weights += [
            getattr(lstm, f"weight_ih_l{layer}"),
            getattr(lstm, f"weight_hh_l{layer}"),
            getattr(lstm, f"bias_ih_l{layer}") + getattr(lstm, f"bias_hh_l{layer}"),
        ]
    out: Tensor = _LastOutputLSTM.apply(x.transpose(0, 1).contiguous(), lstm.hidden_size, *weights)
    return out
