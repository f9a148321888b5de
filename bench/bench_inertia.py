"""Inertia benchmark: how much of a payload's true inertia the learned residual keeps.

Usage::

    .venv/bin/python bench/bench_inertia.py --run runs/demo
    .venv/bin/python bench/bench_inertia.py --run RUN --data other.h5 --samples 500 --json out.json

Issue 13, item 5: "the learned residual keeps >= 70 % of the payload's true inertia on every
joint". At ``--samples`` states per validation environment (payload mass >= ``--min-mass``
kg), spread over its episodes, the context ``z_k = E(history_k)`` comes from the run's
encoder on the real window before the state (rows ``k - n_h .. k - 1`` of
``[q, qd, tau_res]``, as in training), and per joint i

    share_i = H~_ii(q_k, z_k) / ΔH_ii(q_k),   ΔH(q) = H_loaded(q) - H_nominal(q)   [-]

with ``ΔH`` the payload's exact inertia from Pinocchio (``NominalModel.for_world`` of the
dataset's world, with and without ``Payload(mass, com)`` of the episode). Printed per joint:
the median share and its interquartile range over all states, the median share over the states
with ``ΔH_ii > --tiny`` kg·m² and their count, the median row error
``||(H~ - ΔH)_i,:|| / ||ΔH_i,:||`` and the medians of ``ΔH_ii`` and ``H~_ii`` [kg·m²]; below the
table the median ``||H~ - ΔH||_F / ||ΔH||_F``. The verdict uses the median share over all
states: PASS when it is >= 0.70 on every joint. ``--per-env`` adds the median share per
environment. ``--context payload`` (a run trained with ``context_supervision``) gives the taught
entries of ``z_k`` the state's true payload and keeps the encoder's others, as ``cadelac eval
-o context=payload`` does in closed loop: the residual's share with the payload known.
The logic lives in :mod:`cadelac.evaluate.inertia`.

For a model with the friction term (``--set model.friction=viscous_coulomb``) a second table
sets its learned viscous ``b`` and Coulomb ``f`` per joint beside the simulated world's
(the robot spec's identified damping and frictionloss in the realistic world, zero in the
ideal one).
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import torch
from rich.console import Console
from rich.table import Table

from cadelac.dynamics.model import ContextualDeLaN
from cadelac.dynamics.runtime import MODEL_KEY
from cadelac.errors import CadelacError
from cadelac.evaluate.inertia import TINY_DELTA_H, InertiaReport, measure_inertia
from cadelac.io import dataset_fingerprint
from cadelac.io.payload_context import PayloadStandardisation
from cadelac.io.rundir import RunDir
from cadelac.robot import get_robot

GOAL = 0.70


def _f(x: float, fmt: str = ".2f") -> str:
    return "n/a" if not math.isfinite(x) else format(x, fmt)


def render(report: InertiaReport) -> Table:
    s = report.overall
    t = Table()
    for col in ("joint", "share med", "share IQR", f"share ΔH>{s.tiny:g}", "n", "row err"):
        t.add_column(col, justify="right")
    t.add_column("ΔH_ii med", justify="right")
    t.add_column("H~_ii med", justify="right")
    for i, name in enumerate(report.joint_names):
        t.add_row(
            name,
            _f(s.share_median[i]),
            f"{_f(s.share_q25[i])}-{_f(s.share_q75[i])}",
            _f(s.big_share_median[i]),
            str(int(s.n_big[i])),
            _f(s.row_err_median[i]),
            _f(s.delta_h_median[i], ".4f"),
            _f(s.learned_h_median[i], ".4f"),
        )
    return t


def friction_gains(model: ContextualDeLaN, robot: str, world: str) -> dict[str, Any] | None:
    """The learned friction gains beside the world's, or None for a model without them."""
    gains = model.delan.friction_gains()
    if gains is None:
        return None
    b, f = (g.detach().cpu().double().numpy() for g in gains)
    joints = get_robot(robot).joint_dynamics
    real = world == "realistic"
    return {
        "friction_velocity": model.delan.friction_velocity,
        "viscous_learned": b.tolist(),
        "viscous_world": list(joints.damping) if real else [0.0] * len(b),
        "coulomb_learned": f.tolist(),
        "coulomb_world": list(joints.frictionloss) if real else [0.0] * len(f),
    }


def render_friction(gains: dict[str, Any], world: str) -> Table:
    t = Table(
        title=f"friction term (v_s = {gains['friction_velocity']:g} rad/s) against the "
        f"{world} world's",
        title_justify="left",
    )
    cols = ("viscous_learned", "viscous_world", "coulomb_learned", "coulomb_world")
    t.add_column("joint", justify="right")
    for col in ("b learned", "b world", "f learned", "f world"):
        t.add_column(col, justify="right")
    for i in range(len(gains["viscous_learned"])):
        t.add_row(f"j{i + 1}", *(f"{gains[c][i]:.3f}" for c in cols))
    return t


def render_per_env(report: InertiaReport) -> Table:
    t = Table(title="median share H~_ii / ΔH_ii per environment", title_justify="left")
    t.add_column("env", justify="right")
    t.add_column("mass [kg]", justify="right")
    t.add_column("n", justify="right")
    for i in range(len(report.joint_names)):
        t.add_column(f"j{i + 1}", justify="right")
    t.add_column("frob err", justify="right")
    for env, st in sorted(report.per_env.items()):
        m, _ = report.env_payloads[env]
        t.add_row(
            str(env),
            f"{m:.2f}",
            str(st.n_states),
            *(_f(x) for x in st.share_median),
            _f(st.frob_err_median),
        )
    return t


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--run", type=Path, required=True, help="trained run directory")
    ap.add_argument("--data", type=Path, default=None, help="dataset (default: the run's)")
    ap.add_argument("--which", choices=("best", "last"), default="best")
    ap.add_argument("--min-mass", type=float, default=1.0, help="payload mass floor [kg]")
    ap.add_argument("--samples", type=int, default=200, help="states per environment")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--tiny", type=float, default=TINY_DELTA_H, help="ΔH_ii floor [kg·m²]")
    ap.add_argument("--per-env", action="store_true", help="also a table per environment")
    ap.add_argument(
        "--context",
        choices=("encoder", "payload"),
        default="encoder",
        help="payload: the taught entries of z given the true payload (a run trained with "
        "context_supervision; eval's -o context=payload), the others the encoder's",
    )
    ap.add_argument("--json", type=Path, default=None, help="write the results here")
    args = ap.parse_args()

    torch.set_num_threads(1)
    rd = RunDir.open(args.run)
    meta = rd.meta()
    extra = dict(meta.get("extra", {}))
    data = args.data or Path(str(extra["dataset"]))
    state = rd.load_checkpoint(args.which)  # torch.load(..., weights_only=True)
    model = ContextualDeLaN.from_payload(state[MODEL_KEY]).to(torch.float64).eval()
    model.requires_grad_(False)
    epoch = int(state.get("epoch", -1))
    try:
        standard = PayloadStandardisation.from_run(args.run) if args.context == "payload" else None
    except CadelacError as exc:
        raise SystemExit(f"error: {exc}") from None

    report = measure_inertia(
        model,
        data,
        min_mass=args.min_mass,
        samples=args.samples,
        seed=args.seed,
        tiny=args.tiny,
        dtype=torch.float64,
        payload_context=standard,
    )
    same = extra.get("dataset_fingerprint") == dataset_fingerprint(data)
    envs = ", ".join(
        f"{e} ({report.env_payloads[e][0]:.2f} kg)" for e in sorted(report.env_payloads)
    )
    origin = "the run's training data" if same else "NOT the data the run was trained on"
    header = (
        f"run {args.run} ({args.which} checkpoint, epoch {epoch}; context: {args.context})\n"
        f"dataset {data} ({origin}), "
        f"world {report.world}, robot {report.robot}\n"
        f"{len(report.states)} states from {len(report.per_env)} validation environments with "
        f"payload >= {args.min_mass:g} kg, {args.samples} per env, seed {args.seed}: {envs}"
    )
    console = Console(width=max(Console().width, 132))
    console.print(header, highlight=False)
    console.print(render(report))
    s = report.overall
    console.print(
        f"||H~ - ΔH||_F / ||ΔH||_F: median {_f(s.frob_err_median)} "
        f"(IQR {_f(s.frob_err_q25)}-{_f(s.frob_err_q75)})"
    )
    friction = friction_gains(model, report.robot, report.world)
    if friction is not None:
        console.print(render_friction(friction, report.world))
    if args.per_env:
        console.print(render_per_env(report))
    worst = float(np.nanmin(s.share_median)) if np.any(np.isfinite(s.share_median)) else math.nan
    ok = bool(np.all(np.isfinite(s.share_median)) and worst >= GOAL)
    console.print(
        f"{'PASS' if ok else 'FAIL'}: smallest median share {_f(worst)} "
        f"(joint {int(np.nanargmin(s.share_median)) + 1 if math.isfinite(worst) else '-'}; "
        f"goal >= {GOAL:.2f} on every joint)"
    )
    if args.json is not None:
        out = report.to_json_dict() | {
            "run": str(args.run),
            "checkpoint": args.which,
            "context": args.context,
            "epoch": epoch,
            "min_mass": args.min_mass,
            "samples_per_env": args.samples,
            "seed": args.seed,
            "dataset_is_training_data": same,
            "goal": GOAL,
            "pass": ok,
            "friction": friction,
        }
        args.json.write_text(json.dumps(out, indent=2) + "\n")
        console.print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
