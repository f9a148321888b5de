"""Benchmark of one training step of the paper's architecture: samples/s and epoch time.

Usage::

    .venv/bin/python bench/bench_train.py                 # threads 2, batch 1024
    .venv/bin/python bench/bench_train.py --threads 1 --rounds 3
    .venv/bin/python bench/bench_train.py --device cuda   # where present

One step is what ``cadelac train`` runs per batch (batch gather and noise excluded): encoder,
objective with both inertia priors (off in today's defaults, on with ``--config deviations``;
timed with them, the dearer form), backward, Adam. Four variants, timed in the same
process and interleaved round by round (this VM's 2 vCPUs are shared, so single blocks vary
a lot; the median over rounds is reported):

* ``fused LSTM + compiled objective``: what long runs use (``compile: auto`` turns it on);
* ``fused LSTM + eager objective``: short runs;
* ``nn.LSTM + eager objective``: the encoder without the fused kernel;
* ``naive double autograd``: ``nn.LSTM`` and a DeLaN whose c~ and g~ come from nested
  reverse-mode autograd (``create_graph=True``), the way the original DeLaN code does it.

The epoch column projects one pass over the paper's 1.01 M samples from the step time.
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
from cadelac.dynamics import encoder as encoder_module
from cadelac.training.objective import Objective, objective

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


def time_block(step: Callable[[], None], steps: int) -> float:
    t0 = time.perf_counter()
    for _ in range(steps):
        step()
    return (time.perf_counter() - t0) / steps


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--batch", type=int, default=1024)
    ap.add_argument("--steps", type=int, default=20, help="steps per timing block")
    ap.add_argument("--rounds", type=int, default=7, help="interleaved rounds (median)")
    ap.add_argument("--device", default="cpu")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    torch.manual_seed(0)
    model = ContextualDeLaN(ModelConfig()).to(device)
    opt = torch.optim.Adam(model.parameters(), lr=5e-4, fused=True)
    B, nq = args.batch, 7
    history = torch.randn(B, 15, 3 * nq, device=device)
    q, qd, qdd, target = (torch.randn(B, nq, device=device) for _ in range(4))
    inertia_scale = torch.rand(nq, device=device) + 0.1
    n_dir = torch.nn.functional.normalize(torch.randn(B, nq, device=device), dim=-1)
    h_n = torch.rand(B, device=device) + 0.05
    scale = model.tau_res_scale

    def sync() -> None:
        if device.type == "cuda":
            torch.cuda.synchronize()

    default_min_batch = encoder_module.FUSED_MIN_BATCH

    def make_step(loss_fn: Callable[..., torch.Tensor], fused_lstm: bool) -> Callable[[], None]:
        min_batch = default_min_batch if fused_lstm else B + 1

        def step() -> None:
            encoder_module.FUSED_MIN_BATCH = min_batch
            opt.zero_grad(set_to_none=True)
            z = model.encode(history)
            loss = loss_fn(
                model.delan, q, qd, qdd, z, target, scale, inertia_scale, 1e-3, n_dir, h_n, 1.0
            )
            loss.backward()
            opt.step()
            sync()

        return step

    def naive_step() -> None:
        opt.zero_grad(set_to_none=True)
        loss = ((naive_tau(model, history, q, qd, qdd) - target) / scale).square().mean()
        loss.backward()
        opt.step()
        sync()

    ref = naive_tau(model, history, q, qd, qdd).detach()
    torch.testing.assert_close(model(history, q, qd, qdd).detach(), ref, rtol=1e-4, atol=1e-4)

    compiled = Objective(compile=True, batch_size=B)
    t0 = time.perf_counter()
    first = make_step(compiled, True)
    first()
    compile_s = time.perf_counter() - t0
    variants = {
        "fused LSTM + compiled objective": first,
        "fused LSTM + eager objective": make_step(objective, True),
        "nn.LSTM + eager objective": make_step(objective, False),
        "naive double autograd": naive_step,
    }
    times: dict[str, list[float]] = {name: [] for name in variants}
    for step in variants.values():
        for _ in range(3):
            step()
    for _ in range(args.rounds):
        for name, step in variants.items():
            times[name].append(time_block(step, args.steps))
    encoder_module.FUSED_MIN_BATCH = default_min_batch

    t_naive = statistics.median(times["naive double autograd"])
    table = Table(title=f"training step, batch {B}, {args.threads} thread(s), {device}")
    for col in (
        "variant",
        "ms/step (median)",
        "best",
        "samples/s",
        "epoch of 1.01 M [s]",
        "vs naive",
    ):
        table.add_column(col, justify="left" if col == "variant" else "right")
    for name, ts in times.items():
        t = statistics.median(ts)
        table.add_row(
            name,
            f"{t * 1e3:.1f}",
            f"{min(ts) * 1e3:.1f}",
            f"{B / t:,.0f}",
            f"{PAPER_SAMPLES / B * t:.1f}",
            f"{t_naive / t:.1f}x",
        )
    console = Console(width=120)
    console.print(table)
    console.print(
        f"first compiled step (compilation included): {compile_s:.1f} s; "
        "goal: epoch of 1.01 M samples <= 15 s"
    )


if __name__ == "__main__":
    main()
