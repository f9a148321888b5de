"""The figures ``compare`` draws for every scenario of an evaluation (PNG, 110 dpi).

Per scenario (one ``scenario (mode)`` section of the report) and on one *showcase*
episode, the same for every controller (the heaviest payload among the episodes every
controller ran without diverging, else among all logged ones):

* ``<scn>_ee_path.png`` — the end-effector paths, top (x-y) and side (y-z) view, against
  the reference;
* ``<scn>_context_z.png`` — for a controller with a latent context (``z`` logged: cadelac),
  its first principal components over time with the payload events marked, and the
  per-episode mean of the first component against the payload mass; the components are
  those of all its logged samples (at most :data:`PCA_EPISODES` episodes), so the axes
  mean the same in both panels;
* ``<scn>_residual_per_joint.png`` — predicted residual torque ``tau_pred`` against the true
  one ``tau_res`` over time, one row per joint and one column per controller that predicts
  one (each against the residual of its own run, since runs differ);
* ``<scn>_error_boxplots.png`` — per-joint position RMSE and end-effector RMSE across the
  common subset of episodes, one box per controller, with the mean's 95 % bootstrap
  interval (:func:`cadelac.results.statistics.bootstrap_mean`, the tables' intervals) drawn
  over it.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from cadelac.io import EpisodeRecord, open_dataset
from cadelac.results import EvalResults
from cadelac.results.statistics import bootstrap_mean, common_subset, select

PCA_EPISODES = 50
"""Episodes of a controller whose contexts the principal components are fitted on."""
PCA_COMPONENTS = 3
DPI = 110
CONTROLLER_ORDER = ("nominal", "ekf-paper", "ekf", "rls", "lqr", "cadelac", "oracle")


@dataclass(frozen=True)
class FigureFile:
    """A drawn figure: its file, the scenario section it belongs to and a caption."""

    path: Path
    scenario: str  # "chirp (direct)", as the tables name it
    caption: str


def colour(controller: str) -> str:
    """One colour per controller name, the same in every figure."""
    palette = [f"C{i}" for i in range(10)]
    if controller in CONTROLLER_ORDER:
        return palette[CONTROLLER_ORDER.index(controller)]
    return palette[7 + sum(map(ord, controller)) % 3]


def scenario_key(r: EvalResults) -> str:
    """The file-name stem of a result's scenario: ``chirp_direct``."""
    return f"{r.scenario}_{r.mode}"


def scenario_label(r: EvalResults) -> str:
    """The section a result's scenario has in the report: ``chirp (direct)``."""
    return f"{r.scenario} ({r.mode})"


def log_path(r: EvalResults) -> Path:
    """The ``episodes.h5`` beside a result (a result built in memory has none: ``.``)."""
    return (r.directory or Path(".")) / "episodes.h5"


def showcase_episode(rs: Sequence[EvalResults]) -> str | None:
    """The episode every figure of a scenario shows (see the module docstring)."""
    names = common_subset({r.controller: r.episodes for r in rs})
    logged = [r for r in rs if r.directory is not None and log_path(r).is_file()]
    if not logged:
        return None
    pool = names or [e.name for e in logged[0].episodes]
    mass = {e.name: e.payload_mass for r in logged for e in r.episodes}
    # Among the heaviest, the first in order (deterministic).
    return max(pool, key=lambda n: (mass.get(n, 0.0), -pool.index(n)))


def _episode(r: EvalResults, name: str) -> EpisodeRecord | None:
    log = log_path(r)
    if r.directory is None or not log.is_file():
        return None
    with open_dataset(log) as ds:
        if name not in ds.episode_names:
            return None
        return ds.episode(name, dtype=np.float64)


def _mark_events(ax: Any, ep: EpisodeRecord, *, label: bool = True) -> None:
    times = np.atleast_1d(np.asarray(ep.extra_attrs.get("event_times", np.zeros(0)), float))
    masses = np.atleast_1d(np.asarray(ep.extra_attrs.get("event_masses", np.zeros(0)), float))
    for k, te in enumerate(times):
        ax.axvline(float(te), color="0.4", ls=":", lw=1)
        if label and k < masses.size:
            text = f"pick {masses[k]:.1f} kg" if masses[k] > 0 else "drop"
            ax.text(
                float(te),
                1.0,
                " " + text,
                transform=ax.get_xaxis_transform(),
                fontsize=7,
                va="top",
                ha="left",
                color="0.3",
            )


def _save(fig: Any, path: Path) -> Path:
    import matplotlib.pyplot as plt

    fig.savefig(path, dpi=DPI, bbox_inches="tight")
    plt.close(fig)
    return path


def ee_paths(eps: Mapping[str, EpisodeRecord], title: str, path: Path) -> Path:
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 4.5))
    ref = next(iter(eps.values())).extra_arrays["ee_ref"]
    for ax, (i, j), names in zip(axes, ((0, 1), (1, 2)), (("x", "y"), ("y", "z")), strict=True):
        ax.plot(ref[:, i], ref[:, j], "k--", lw=1.5, label="reference")
        for c, ep in eps.items():
            p = ep.extra_arrays["ee_pos"]
            ax.plot(p[:, i], p[:, j], lw=1, color=colour(c), label=c)
        ax.set_xlabel(f"{names[0]} [m]")
        ax.set_ylabel(f"{names[1]} [m]")
        ax.axis("equal")
        ax.grid(alpha=0.3)
    axes[0].set_title("top view")
    axes[1].set_title("side view")
    axes[1].legend(fontsize=8)
    fig.suptitle(title)
    return _save(fig, path)


def _pca(samples: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean (nz,), the first ``k`` principal directions (k, nz) and their explained
    variance ratios (k,) of ``samples`` (N, nz)."""
    mean = samples.mean(axis=0)
    _, s, vt = np.linalg.svd(samples - mean, full_matrices=False)
    var = s**2
    ratio = var / var.sum() if var.sum() > 0 else np.zeros_like(var)
    k = min(k, vt.shape[0])
    return mean, vt[:k], ratio[:k]


def context_z(r: EvalResults, ep: EpisodeRecord, title: str, path: Path) -> Path | None:
    """The context figure of one controller (None when its log holds no ``z``)."""
    import matplotlib.pyplot as plt

    if "z" not in ep.extra_arrays:
        return None
    per_episode: list[tuple[float, np.ndarray]] = []
    with open_dataset(log_path(r)) as ds:
        if "z" not in ds.array_names:
            return None
        for name in ds.episode_names[:PCA_EPISODES]:
            e = ds.episode(name, dtype=np.float64)
            per_episode.append((e.payload_mass, e.extra_arrays["z"]))
    mean, comps, ratio = _pca(np.concatenate([z for _, z in per_episode]), PCA_COMPONENTS)
    pcs = (ep.extra_arrays["z"] - mean) @ comps.T
    m = np.array([pm for pm, _ in per_episode])
    by_mass = len(per_episode) > 1 and np.ptp(m) > 0  # a second panel only if it says something
    fig, axes_ = plt.subplots(
        1,
        2 if by_mass else 1,
        figsize=(12, 4) if by_mass else (9, 4),
        gridspec_kw={"width_ratios": [3, 1.2]} if by_mass else None,
        constrained_layout=True,
        squeeze=False,
    )
    axes = axes_[0]
    for i in range(pcs.shape[1]):
        axes[0].plot(ep.t, pcs[:, i], lw=1.2, label=f"PC{i + 1} ({100 * ratio[i]:.0f} % var.)")
    _mark_events(axes[0], ep)
    mass = ep.extra_arrays.get("payload_mass_t")
    if mass is not None and np.ptp(mass) > 0:
        twin = axes[0].twinx()
        twin.fill_between(ep.t, 0, mass, step="post", color="0.5", alpha=0.12, lw=0)
        twin.set_ylabel("payload [kg]", color="0.4")
    axes[0].set_xlabel("t [s]")
    axes[0].set_ylabel("principal component of z")
    axes[0].set_title(f"{ep.name} (payload events dotted)")
    axes[0].legend(fontsize=8, loc="lower left")
    axes[0].grid(alpha=0.3)
    if not by_mass:
        fig.suptitle(title)
        return _save(fig, path)
    pc1 = np.array([float(((z - mean) @ comps[0]).mean()) for _, z in per_episode])
    axes[1].scatter(m, pc1, s=18, color=colour(r.controller))
    axes[1].set_xlabel("episode payload mass [kg]")
    axes[1].set_ylabel("mean PC1 over the episode")
    axes[1].set_title(f"{len(m)} episodes")
    axes[1].grid(alpha=0.3)
    fig.suptitle(title)
    return _save(fig, path)


def residuals(eps: Mapping[str, EpisodeRecord], title: str, path: Path) -> Path | None:
    """Predicted vs true residual torque per joint (None when no controller predicts one)."""
    import matplotlib.pyplot as plt

    models = {c: ep for c, ep in eps.items() if np.any(ep.extra_arrays["tau_pred"] != 0.0)}
    if not models:
        return None
    nq = next(iter(models.values())).nq
    fig, axes = plt.subplots(
        nq,
        len(models),
        figsize=(3.6 * len(models) + 1, 1.35 * nq + 1),
        sharex=True,
        squeeze=False,
    )
    for col, (c, ep) in enumerate(models.items()):
        for j in range(nq):
            ax = axes[j, col]
            ax.plot(ep.t, ep.tau_res[:, j], color="k", lw=0.8, label="true")
            ax.plot(
                ep.t, ep.extra_arrays["tau_pred"][:, j], color=colour(c), lw=1.0, label="predicted"
            )
            _mark_events(ax, ep, label=False)
            ax.grid(alpha=0.3)
            ax.tick_params(labelsize=7)
            if col == 0:
                ax.set_ylabel(f"q{j + 1} [N·m]", fontsize=8)
        axes[0, col].set_title(c)
        axes[-1, col].set_xlabel("t [s]")
    axes[0, 0].legend(fontsize=7, loc="upper right")
    fig.suptitle(title)
    fig.tight_layout()
    return _save(fig, path)


def error_boxplots(rs: Sequence[EvalResults], title: str, path: Path) -> Path:
    """Per-joint position RMSE and EE RMSE boxes across episodes, with the mean's interval."""
    import matplotlib.pyplot as plt

    names = common_subset({r.controller: r.episodes for r in rs})
    ctrls = [r.controller for r in rs]
    eps = {r.controller: (select(r.episodes, names) if names else list(r.episodes)) for r in rs}
    nq = rs[0].nq
    fig, axes = plt.subplots(
        1, 2, figsize=(13, 4.2), gridspec_kw={"width_ratios": [4, 1]}, constrained_layout=True
    )
    width = 0.8 / len(ctrls)
    for i, c in enumerate(ctrls):
        data = np.array([e.position_rmse for e in eps[c]], dtype=float).reshape(-1, nq)
        pos = np.arange(nq) + (i - (len(ctrls) - 1) / 2) * width
        box = axes[0].boxplot(
            data,
            positions=pos,
            widths=width * 0.85,
            patch_artist=True,
            showfliers=False,
            manage_ticks=False,
        )
        for patch in box["boxes"]:
            patch.set(facecolor=colour(c), alpha=0.35)
        iv = bootstrap_mean(data)
        axes[0].errorbar(
            pos,
            iv.value,
            yerr=[iv.value - iv.low, iv.high - iv.value],
            fmt="o",
            ms=3,
            color=colour(c),
            capsize=2,
            label=c,
        )
        ee = 1e3 * np.array([e.ee_rmse for e in eps[c]], dtype=float)
        b2 = axes[1].boxplot(
            [ee],
            positions=[i],
            widths=0.7,
            patch_artist=True,
            showfliers=False,
            manage_ticks=False,
        )
        b2["boxes"][0].set(facecolor=colour(c), alpha=0.35)
        ie = bootstrap_mean(ee)
        axes[1].errorbar(
            [i],
            [float(ie.value)],
            yerr=[[float(ie.value - ie.low)], [float(ie.high - ie.value)]],
            fmt="o",
            ms=3,
            color=colour(c),
            capsize=2,
        )
    axes[0].set_xticks(np.arange(nq), [f"q{j + 1}" for j in range(nq)])
    axes[0].set_ylabel("position RMSE per episode [rad]")
    axes[0].set_yscale("log")
    axes[0].grid(alpha=0.3, which="both")
    axes[0].legend(fontsize=8, ncols=min(len(ctrls), 4))
    axes[1].set_xticks(range(len(ctrls)), ctrls, rotation=45, ha="right", fontsize=8)
    axes[1].set_ylabel("EE RMSE per episode [mm]")
    axes[1].grid(alpha=0.3)
    n = len(names) if names else max(len(v) for v in eps.values())
    subset = "common subset" if names else "all episodes (no common subset)"
    fig.suptitle(f"{title}: {n} episodes, {subset}; dots: mean with 95 % bootstrap interval")
    return _save(fig, path)


def make_figures(results: Sequence[EvalResults], out_dir: Path) -> list[FigureFile]:
    """Every figure of every scenario into ``out_dir``, in report order."""
    import matplotlib

    matplotlib.use("Agg")

    by_scn: dict[str, list[EvalResults]] = defaultdict(list)
    for r in results:
        by_scn[scenario_key(r)].append(r)
    figs: list[FigureFile] = []
    for scn, rs in sorted(by_scn.items()):
        rs = sorted(rs, key=lambda r: r.controller)
        label = scenario_label(rs[0])

        def add(path: Path | None, caption: str, label: str = label) -> None:
            if path is not None:
                figs.append(FigureFile(path, label, caption))

        name = showcase_episode(rs)
        eps: dict[str, EpisodeRecord] = {}
        if name is not None:
            for r in rs:
                ep = _episode(r, name)
                if ep is not None:
                    eps[r.controller] = ep
        if eps:
            mass = max(e.payload_mass for e in eps.values())
            add(
                ee_paths(
                    eps,
                    f"end-effector path, {label}, {name} ({mass:.1f} kg)",
                    out_dir / f"{scn}_ee_path.png",
                ),
                f"End-effector paths of episode {name}, top and side view, against the "
                "reference (dashed).",
            )
            for r in rs:
                c = r.controller
                if c in eps:
                    add(
                        context_z(
                            r,
                            eps[c],
                            f"latent context z of {c}, {label}",
                            out_dir / f"{scn}_context_z_{c}.png",
                        ),
                        f"Latent context z of {c}: its first principal components over "
                        f"episode {name}, payload events dotted and the payload mass shaded.",
                    )
            add(
                residuals(
                    eps,
                    f"residual torque, predicted vs true, {label}, {name}",
                    out_dir / f"{scn}_residual_per_joint.png",
                ),
                f"Residual torque per joint over episode {name}: each controller's "
                "prediction against the true residual of its own run.",
            )
        add(
            error_boxplots(rs, f"tracking error, {label}", out_dir / f"{scn}_error_boxplots.png"),
            "Per-episode position RMSE per joint and end-effector RMSE; dots and bars: the "
            "mean and its 95 % bootstrap interval, as in the tables.",
        )
    return figs
