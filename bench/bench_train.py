"""Benchmark of one training step of the paper's architecture: samples/s and epoch time.

Usage::

    .venv/bin/python bench/bench_train.py                 # threads 2, batch 1024
    .venv/bin/python bench/bench_train.py --threads 1 --steps 100
    .venv/bin/python bench/bench_train.py --device cuda   # where present

Measures a full Adam step (batch gather excluded: it is an index_select, ~1 % of the step)
of (i) this project's model: forward-mode q-Jacobians in the DeLaN (and ``nn.LSTM``), and
(ii) a naive reference in the same process: the same ``nn.LSTM`` and a DeLaN whose
c~ and g~ come from nested reverse-mode autograd (``create_graph=True``), the way the
original DeLaN code computes them. Reports the median of ``--repeats`` timing blocks (this
VM's 2 vCPUs are shared, so single blocks vary a lot) and projects the time of one epoch over
the paper's 1.01 M samples.
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable

import torch
from rich.console import Console
from rich.table import Table

from cadelac.dynamics import ContextualDeLaN, ModelConfig

PAPER_SAMPLES = 1_010_000


def naive_tau(model: ContextualDeLaN, history, q, qd, qdd) -> torch.Tensor:
    """Residual torque with nn.LSTM and nested autograd for the q-derivatives."""
    out, _ = model.encoder.lstm((history - model.encoder.input_mean) / model.encoder.input_std)
    z = model.encoder.head(out[:, -1])
    delan = model.delan
    q = q.detach().requires_grad_(True)
    H = delan.mass_matrix(q, z)
    Hqd = (H @ qd.unsqueeze(-1)).squeeze(-1)
    quad = (qd * Hqd).sum()
    dquad = torch.autograd.grad(quad, q, create_graph=True)[0]
    # dH/dt qd = d(H qd)/dq · qd: one vector-Jacobian product per joint.
    Hdot_qd = torch.stack(
        [
            (torch.autograd.grad(Hqd[:, i].sum(), q, create_graph=True)[0] * qd).sum(-1)
            for i in range(q.shape[1])
        ],
        dim=-1,
    )
    g = torch.autograd.grad(delan.potential(q, z).sum(), q, create_graph=True)[0]
    return (H @ qdd.unsqueeze(-1)).squeeze(-1) + Hdot_qd - 0.5 * dquad + g


def time_steps(step: Callable[[], None], steps: int, repeats: int) -> list[float]:
    for _ in range(3):
        step()
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(steps):
            step()
        out.append((time.perf_counter() - t0) / steps)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--batch", type=int, default=1024)
    ap.add_argument("--steps", type=int, default=30, help="steps per timing block")
    ap.add_argument("--repeats", type=int, default=5, help="timing blocks (median reported)")
    ap.add_argument("--naive-steps", type=int, default=5)
    ap.add_argument("--device", default="cpu")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    torch.manual_seed(0)
    model = ContextualDeLaN(ModelConfig()).to(device)
    opt = torch.optim.Adam(model.parameters(), lr=5e-4)
    B = args.batch
    history = torch.randn(B, 15, 21, device=device)
    q, qd, qdd, target = (torch.randn(B, 7, device=device) for _ in range(4))

    def sync() -> None:
        if device.type == "cuda":
            torch.cuda.synchronize()

    def fast_step() -> None:
        opt.zero_grad(set_to_none=True)
        loss = (model(history, q, qd, qdd) - target).square().mean()
        loss.backward()
        opt.step()
        sync()

    def naive_step() -> None:
        opt.zero_grad(set_to_none=True)
        loss = (naive_tau(model, history, q, qd, qdd) - target).square().mean()
        loss.backward()
        opt.step()
        sync()

    ref = naive_tau(model, history, q, qd, qdd).detach()
    torch.testing.assert_close(model(history, q, qd, qdd).detach(), ref, rtol=1e-4, atol=1e-4)

    fast = time_steps(fast_step, args.steps, args.repeats)
    naive = time_steps(naive_step, args.naive_steps, args.repeats)
    t_fast, t_naive = statistics.median(fast), statistics.median(naive)
    table = Table(title=f"training step, batch {B}, {args.threads} thread(s), {device}")
    for col in ("model", "ms/step (median)", "best", "samples/s", "epoch of 1.01 M [s]"):
        table.add_column(col, justify="right" if col != "model" else "left")
    for name, times, t in (
        ("this project", fast, t_fast),
        ("naive double autograd", naive, t_naive),
    ):
        table.add_row(
            name,
            f"{t * 1e3:.1f}",
            f"{min(times) * 1e3:.1f}",
            f"{B / t:,.0f}",
            f"{PAPER_SAMPLES / B * t:.1f}",
        )
    console = Console()
    console.print(table)
    console.print(
        f"speed-up over the naive reference: {t_naive / t_fast:.1f}x (goal: epoch <= 15 s)"
    )


if __name__ == "__main__":
    main()
