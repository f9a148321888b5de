"""``compare``: the paper's tables and figures from any set of evaluation outputs.

Reads ``eval_results.json`` (and ``episodes.h5`` for the figures) of each directory, groups
them by scenario, and writes ``report.md``, ``*.csv`` tables and PNG figures. In every table
the best controller per column is marked (``**bold**`` in Markdown, ``*`` in CSV).
End-effector RMSE reduction against the nominal MPC is ``100 (1 - e_ctrl / e_nominal)`` [%].
"""

from __future__ import annotations

import csv
import json
from collections import defaultdict
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from cadelac.errors import CadelacError
from cadelac.evaluate.runner import RESULTS_FILE


@dataclass
class Table:
    title: str
    columns: list[str]
    rows: dict[str, list[float]]  # controller -> values
    lower_is_better: bool = True
    unit: str = ""
    paper_rows: dict[str, list[float]] = field(default_factory=dict)
    excluded: set[str] = field(default_factory=set)  # controllers with diverged episodes
    ranked: int | None = None  # only the first `ranked` columns get a best mark

    def __post_init__(self) -> None:
        self.paper_rows = {k: v for k, v in self.paper_rows.items() if isinstance(v, list)}

    def best(self) -> list[str | None]:
        """Best controller per column; controllers with diverged episodes never win (their
        metrics cover only the samples before divergence)."""
        out: list[str | None] = []
        for j in range(len(self.columns)):
            if self.ranked is not None and j >= self.ranked:
                out.append(None)
                continue
            vals = {
                k: v[j]
                for k, v in self.rows.items()
                if np.isfinite(v[j]) and k not in self.excluded
            }
            if not vals:
                out.append(None)
                continue
            pick = min if self.lower_is_better else max
            out.append(pick(vals, key=lambda k: vals[k]))
        return out


def load_results(dirs: list[Path]) -> list[dict[str, Any]]:
    out = []
    for d in dirs:
        f = d / RESULTS_FILE if d.is_dir() else d
        if not f.is_file():
            raise CadelacError(f"{d}: no {RESULTS_FILE} (is it a `cadelac eval` output?)")
        try:
            res = json.loads(f.read_text())
        except ValueError as exc:
            raise CadelacError(f"{f}: not valid JSON ({exc})") from None
        if res.get("format") != "cadelac-eval-results":
            raise CadelacError(f"{f}: not a cadelac eval results file")
        res["_dir"] = str(f.parent)
        out.append(res)
    return out


def paper_tables() -> dict[str, Any]:
    return json.loads(resources.files("cadelac").joinpath("paper/tables.json").read_text())


def build_tables(results: list[dict[str, Any]]) -> dict[str, list[Table]]:
    """Per scenario: residual RMSE, position/velocity RMSE, timing and EE reduction tables."""
    by_scn: dict[str, dict[str, dict[str, Any]]] = defaultdict(dict)
    for r in results:
        by_scn[f"{r['scenario']} ({r['mode']})"][r["controller"]] = r
    paper = paper_tables()
    out: dict[str, list[Table]] = {}
    for scn, ctrls in sorted(by_scn.items()):
        joints = [f"q{i + 1}" for i in range(len(next(iter(ctrls.values()))["joint_names"]))]
        agg = {c: r["aggregate"] for c, r in ctrls.items()}
        tabs = [
            Table(
                "residual-torque RMSE",
                joints,
                {c: a["residual_rmse"] for c, a in agg.items()},
                unit="N·m",
            ),
            Table(
                "position tracking RMSE",
                joints,
                {c: a["position_rmse"] for c, a in agg.items()},
                unit="rad",
            ),
            Table(
                "velocity tracking RMSE",
                joints,
                {c: a["velocity_rmse"] for c, a in agg.items()},
                unit="rad/s",
            ),
            Table(
                "controller time",
                ["t_total p50", "t_model p50", "t_total p99", "misses"],
                {
                    c: [
                        r["timing_ms"]["total"]["p50"],
                        r["timing_ms"]["model"]["p50"],
                        r["timing_ms"]["total"]["p99"],
                        float(r["timing_ms"]["total"].get("deadline_misses", 0)),
                    ]
                    for c, r in ctrls.items()
                },
                unit="ms",
            ),
        ]
        # The paper's rows beside ours: the simulation study for chirp, the (hardware)
        # pick-and-place experiment for pick-place.
        sources = {
            "chirp": ("sim_residual_torque_rmse", "sim_tracking_rmse"),
            "pick-place": ("real_pickplace_residual_torque_rmse", "real_pickplace_tracking_rmse"),
        }.get(scn.split(" ", 1)[0])
        if sources is not None:
            for t, rows in zip(
                tabs,
                (
                    paper[sources[0]],
                    paper[sources[1]]["position"],
                    paper[sources[1]]["velocity"],
                ),
                strict=False,
            ):
                t.paper_rows = {k: v for k, v in rows.items() if isinstance(v, list)}
        diverged = {c for c, a in agg.items() if a["diverged"] > 0}
        for t in tabs:
            t.excluded = diverged
        if "nominal" in agg:
            base = agg["nominal"]["ee_rmse"]
            tabs.append(
                Table(
                    "end-effector RMSE and reduction vs nominal MPC",
                    ["EE RMSE [mm]", "reduction [%]", "diverged"],
                    {
                        c: [
                            1e3 * a["ee_rmse"],
                            100.0 * (1.0 - a["ee_rmse"] / base) if base > 0 else 0.0,
                            float(a["diverged"]),
                        ]
                        for c, a in agg.items()
                    },
                    unit="",
                    excluded=diverged,
                    ranked=1,
                )
            )
        out[scn] = tabs
    return out


def _fmt(v: float) -> str:
    return f"{v:.4g}" if np.isfinite(v) else "—"


def write_markdown(tables: dict[str, list[Table]], path: Path, figures: list[str]) -> None:
    lines = ["# CaDeLaC comparison", ""]
    for scn, tabs in tables.items():
        lines += [f"## {scn}", ""]
        for t in tabs:
            unit = f" [{t.unit}]" if t.unit else ""
            lines += [
                f"### {t.title}{unit}",
                "",
                "| controller | " + " | ".join(t.columns) + " |",
                "|---" * (len(t.columns) + 1) + "|",
            ]
            best = t.best()
            for c, vals in sorted(t.rows.items()):
                cells = [f"**{_fmt(v)}**" if best[j] == c else _fmt(v) for j, v in enumerate(vals)]
                lines.append(f"| {c} | " + " | ".join(cells) + " |")
            for c, vals in t.paper_rows.items():
                lines.append(f"| paper: {c} | " + " | ".join(_fmt(v) for v in vals) + " |")
            lines.append("")
    if figures:
        lines += ["## Figures", ""] + [f"![{Path(f).stem}]({Path(f).name})" for f in figures]
    path.write_text("\n".join(lines) + "\n")


def write_csv(tables: dict[str, list[Table]], out_dir: Path) -> list[Path]:
    paths = []
    for scn, tabs in tables.items():
        slug = scn.replace(" ", "_").replace("(", "").replace(")", "")
        p = out_dir / f"{slug}.csv"
        with p.open("w", newline="") as f:
            w = csv.writer(f)
            for t in tabs:
                w.writerow([t.title, t.unit])
                w.writerow(["controller", *t.columns])
                best = t.best()
                for c, vals in sorted(t.rows.items()):
                    w.writerow(
                        [c] + [f"{v:.6g}{'*' if best[j] == c else ''}" for j, v in enumerate(vals)]
                    )
                for c, vals in t.paper_rows.items():
                    w.writerow([f"paper:{c}", *vals])
                w.writerow([])
        paths.append(p)
    return paths


def make_figures(results: list[dict[str, Any]], out_dir: Path) -> list[Path]:
    """EE paths, joint tracking, residual torque over time (payload markers), RMSE bars."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from cadelac.io.dataset import open_dataset

    figs: list[Path] = []
    by_scn: dict[str, list[dict[str, Any]]] = defaultdict(list)
    for r in results:
        by_scn[f"{r['scenario']}_{r['mode']}"].append(r)
    for scn, rs in sorted(by_scn.items()):
        rs = sorted(rs, key=lambda r: r["controller"])
        first: dict[str, Any] = {}
        for r in rs:
            log = Path(r["_dir"]) / "episodes.h5"
            if log.is_file():
                with open_dataset(log) as ds:
                    names = ds.episode_names
                    # The heaviest episode shows the payload's effect best.
                    eps = [ds.episode(n) for n in names]
                    first[r["controller"]] = max(eps, key=lambda e: e.payload_mass)
        if first:
            fig, ax = plt.subplots(figsize=(6, 5))
            ref = next(iter(first.values())).extra_arrays["ee_ref"]
            ax.plot(ref[:, 1], ref[:, 2], "k--", lw=1.5, label="reference")
            for c, ep in first.items():
                p = ep.extra_arrays["ee_pos"]
                ax.plot(p[:, 1], p[:, 2], lw=1, label=c)
            ax.set_xlabel("y [m]")
            ax.set_ylabel("z [m]")
            ax.set_title(f"end-effector path, {scn} (payload {ep.payload_mass:.1f} kg)")
            ax.axis("equal")
            ax.legend()
            figs.append(out_dir / f"{scn}_ee_path.png")
            fig.savefig(figs[-1], dpi=110, bbox_inches="tight")
            plt.close(fig)

            fig, axes = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
            for c, ep in first.items():
                axes[0].plot(ep.t, ep.q[:, 3] - ep.q_ref[:, 3], lw=1, label=c)
                axes[1].plot(ep.t, ep.extra_arrays["tau_pred"][:, 3], lw=1, label=f"{c} predicted")
            ep0 = next(iter(first.values()))
            axes[1].plot(ep0.t, ep0.tau_res[:, 3], "k", lw=1.2, label="actual (nominal MPC run)")
            ev = np.asarray(ep0.extra_attrs.get("event_times", np.zeros(0)))
            for a in axes:
                for te in np.atleast_1d(ev):
                    a.axvline(float(te), color="grey", ls=":")
            axes[0].set_ylabel("q4 error [rad]")
            axes[1].set_ylabel("q4 residual torque [N·m]")
            axes[1].set_xlabel("t [s]")
            axes[0].legend(fontsize=7)
            axes[1].legend(fontsize=7)
            figs.append(out_dir / f"{scn}_joint4_over_time.png")
            fig.savefig(figs[-1], dpi=110, bbox_inches="tight")
            plt.close(fig)

        fig, ax = plt.subplots(figsize=(8, 4))
        nj = len(rs[0]["aggregate"]["position_rmse"])
        width = 0.8 / len(rs)
        for i, r in enumerate(rs):
            ax.bar(
                np.arange(nj) + i * width,
                r["aggregate"]["position_rmse"],
                width,
                label=r["controller"],
            )
        ax.set_xticks(np.arange(nj) + 0.4 - width / 2, [f"q{j + 1}" for j in range(nj)])
        ax.set_ylabel("position RMSE [rad]")
        ax.set_title(f"per-joint position RMSE, {scn}")
        ax.legend()
        figs.append(out_dir / f"{scn}_rmse_bars.png")
        fig.savefig(figs[-1], dpi=110, bbox_inches="tight")
        plt.close(fig)
    return figs


def compare(
    dirs: list[Path], out_dir: Path, *, figures: bool = True
) -> tuple[dict[str, list[Table]], Path]:
    results = load_results(dirs)
    out_dir.mkdir(parents=True, exist_ok=True)
    tables = build_tables(results)
    figs = make_figures(results, out_dir) if figures else []
    write_csv(tables, out_dir)
    report = out_dir / "report.md"
    write_markdown(tables, report, [str(f) for f in figs])
    return tables, report
