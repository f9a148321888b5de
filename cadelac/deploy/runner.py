"""``deploy``: a controller on a robot backend, end to end.

Resolve the arm (``--arm``, else the backend's: FR3 for pylibfranka/franky, Panda for
panda-py; else the run's), refuse a run trained for another arm, load and check the
reference, ask before commanding a non-loopback robot, start the feed-forward worker, run
the 1 kHz loop and write the logs (:mod:`cadelac.deploy.logs`).
"""

from __future__ import annotations

import dataclasses
import json
import os
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from cadelac import __version__
from cadelac.deploy.feedforward import PolicySpec, make_feedforward
from cadelac.deploy.logs import episode_record, loop_record, loop_timing
from cadelac.deploy.loop import LoopConfig, LoopResult, run_loop
from cadelac.deploy.reference import DeployReference, check_reference, load_reference
from cadelac.deploy.robots import (
    DEFAULT_ARM,
    Robot,
    RobotState,
    is_loopback,
    make_robot,
    parse_robot_url,
)
from cadelac.deploy.safety import SafetyLimits, StateGuard
from cadelac.errors import CadelacError, ConfigError, RunDirError
from cadelac.evaluate.metrics import aggregate, episode_metrics, timing_stats
from cadelac.evaluate.runner import RESULTS_FILE
from cadelac.io.dataset import DatasetAttrs, write_log
from cadelac.robot import NominalModel, get_robot
from cadelac.robot.payload import NO_PAYLOAD, Payload

SUMMARY_FILE = "deploy_summary.json"
_ROBOT_KEYS = ("robot", "data.robot", "dataset.robot", "model.robot", "extra.robot")


class DeployAborted(CadelacError):
    """The operator declined, or the deploy stopped before completing the reference."""


@dataclass(frozen=True)
class DeployConfig:
    """One deploy.

    Attributes:
        robot: ``sim``, ``mock``, ``pylibfranka://HOST``, ``franky://HOST``, ``panda-py://HOST``.
        controller: registered policy name.
        run_dir: trained run (learned controllers).
        arm: registered arm whose nominal model is used (default: from the backend / run).
        trained_on: the arm a run was trained for when its config does not record it.
        reference: scenario name or reference file.
        episode: which episode of the scenario.
        duration: seconds of the reference to track (default: all of it).
        time_scale: play the reference this many times slower (>= 1 for first trials).
        seed: scenario seed.
        feedforward: ``process``, ``thread`` or ``inline`` (default: inline for a
            non-real-time sim, else process).
        realtime: pace the sim backend to wall time.
        payload: attached in the sim backend; recorded in the logs (default: the scenario's
            payload for sim, none for a real robot unless given).
        dry_run: connect and read the state only.
        loop: loop, gains and safety settings.
        options: policy options.
        factory: ``module:callable`` policy factory (overrides the registry).
    """

    robot: str = "sim"
    controller: str = "cadelac"
    run_dir: str | None = None
    arm: str | None = None
    trained_on: str | None = None
    reference: str = "lemniscate"
    episode: int = 0
    duration: float | None = None
    time_scale: float = 1.0
    seed: int = 1
    feedforward: str | None = None
    realtime: bool = True
    payload: tuple[float, tuple[float, float, float]] | None = None
    dry_run: bool = False
    loop: LoopConfig = field(default_factory=LoopConfig)
    options: dict[str, Any] = field(default_factory=dict)
    factory: str | None = None

    def __post_init__(self) -> None:
        parse_robot_url(self.robot)
        if not self.time_scale >= 1.0:
            raise ConfigError("time_scale must be >= 1 (deploy never speeds a reference up)")
        if self.episode < 0:
            raise ConfigError("episode must be >= 0")
        if self.feedforward not in (None, "process", "thread", "inline"):
            raise ConfigError("feedforward must be process, thread or inline")

    def to_dict(self) -> dict[str, Any]:
        return json.loads(json.dumps(dataclasses.asdict(self), default=str))


@dataclass
class DeployOutput:
    out_dir: Path | None
    summary: dict[str, Any]
    result: LoopResult | None
    state: RobotState | None = None


class _Scaled:
    """A reference played ``s`` times slower: ``q(t / s)``, ``qd / s``, ``qdd / s²``."""

    def __init__(self, ref: Any, s: float) -> None:
        self.ref, self.s = ref, s

    def evaluate(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        q, qd, qdd = self.ref.evaluate(np.asarray(t) / self.s)
        return q, qd / self.s, qdd / self.s**2


def resolve_arm(config: DeployConfig) -> str:
    if config.arm:
        return config.arm
    url = parse_robot_url(config.robot)
    if url.backend in DEFAULT_ARM:
        return DEFAULT_ARM[url.backend]
    if config.run_dir:
        found = trained_robot(Path(config.run_dir))
        if found:
            return found
    return config.trained_on or "panda"


def _lookup(d: Mapping[str, Any], dotted: str) -> Any:
    cur: Any = d
    for part in dotted.split("."):
        if not isinstance(cur, Mapping) or part not in cur:
            return None
        cur = cur[part]
    return cur


def trained_robot(run_dir: Path) -> str | None:
    """The arm a run was trained for, from its config or meta (or its dataset's attrs)."""
    from cadelac.io.rundir import RunDir

    run = RunDir.open(run_dir)
    sources: list[Mapping[str, Any]] = [run.stored_config(), run.meta()]
    for src in sources:
        for key in _ROBOT_KEYS:
            v = _lookup(src, key)
            if isinstance(v, str) and v:
                return v
    for src in sources:
        for key in ("data", "dataset", "data_path", "extra.dataset", "extra.data"):
            v = _lookup(src, key)
            if isinstance(v, str) and v.endswith(".h5") and Path(v).is_file():
                from cadelac.io.dataset import open_dataset

                with open_dataset(v) as ds:
                    return ds.attrs.robot
    return None


def check_run_robot(config: DeployConfig, arm: str) -> str | None:
    """Refuse a run trained for another arm; returns the arm it was trained for."""
    if not config.run_dir:
        return None
    found = trained_robot(Path(config.run_dir))
    if found is None:
        if config.trained_on is None:
            raise RunDirError(
                f"{config.run_dir} does not record which arm it was trained for; pass "
                f"--trained-on ARM to state it (deploying on {arm})"
            )
        found = config.trained_on
    if found != arm:
        raise RunDirError(
            f"{config.run_dir} was trained for the {found!r} arm; refusing to deploy it on "
            f"{arm!r} (its nominal model and residual would not match the arm)"
        )
    return found


def _reference(config: DeployConfig, spec: Any) -> DeployReference:
    ref = load_reference(
        config.reference,
        spec,
        episode=config.episode,
        duration=None if config.duration is None else config.duration / config.time_scale,
        seed=config.seed,
    )
    if config.time_scale != 1.0:
        ref = dataclasses.replace(
            ref,
            reference=_Scaled(ref.reference, config.time_scale),
            duration=ref.duration * config.time_scale,
            events=tuple(
                dataclasses.replace(e, time=e.time * config.time_scale) for e in ref.events
            ),
            name=f"{ref.name}x{config.time_scale:g}",
        )
    return ref


def deploy(
    config: DeployConfig,
    out_dir: Path | None,
    *,
    confirm: Callable[[str], bool] | None = None,
    force: bool = False,
    robot: Robot | None = None,
    policy: Any = None,
    on_status: Callable[[str], None] | None = None,
) -> DeployOutput:
    """Run one deploy; write its logs into ``out_dir`` (not for a dry run).

    Args:
        confirm: asked before commanding a robot that is not on loopback; the deploy aborts
            unless it returns True (None: refuse such robots).
        robot: an already built backend (tests), instead of one from ``config.robot``.
        policy: an already built policy (thread/inline feed-forward only).

    Raises:
        DeployAborted: the operator declined; RunDirError, ConfigError: bad inputs.
        The loop's stop reason is in the summary; an exception inside it is re-raised
        after the robot stopped and the logs were written.
    """
    say = on_status or (lambda msg: None)
    url = parse_robot_url(config.robot)
    arm = resolve_arm(config)
    spec = get_robot(arm)
    nominal = NominalModel(spec)
    trained = check_run_robot(config, arm)
    limits = SafetyLimits.for_robot(spec, config.loop.safety)
    ref = _reference(config, spec)
    try:
        check_reference(ref, limits)
        ref_check = "ok"
    except ConfigError as exc:
        if not config.dry_run:
            raise
        ref_check = str(exc)
    if config.payload is not None:
        payload = Payload(config.payload[0], config.payload[1])
    elif url.backend in ("sim", "mock"):
        payload = ref.payload
    else:
        payload = NO_PAYLOAD
    exists = out_dir is not None and (out_dir / RESULTS_FILE).exists()
    if exists and not config.dry_run and not force:
        raise RunDirError(f"{out_dir} already holds {RESULTS_FILE}; pass --force or another --out")
    if not config.dry_run and url.host and not is_loopback(url.host):
        question = (
            f"Command the {arm} at {url.host} ({url.backend}) with {config.controller} on "
            f"{ref.name} for {ref.duration:.1f} s? Keep the user stop in reach."
        )
        if confirm is None or not confirm(question):
            raise DeployAborted("not confirmed; nothing was commanded")

    if robot is None:
        opts: dict[str, Any] = {}
        if url.backend == "sim":
            opts = {"realtime": config.realtime, "payload": payload}
        elif url.backend == "franky":
            opts = {"kp": config.loop.kp, "kd": config.loop.kd}
        robot = make_robot(url, spec, config.loop.safety, **opts)
    mode = config.feedforward or ("inline" if not robot.realtime else "process")

    if config.dry_run:
        with robot:
            state = robot.read_state()
        why = StateGuard(limits).check(state.q, state.qd, None)
        summary = {
            "dry_run": True,
            "robot": robot.describe(),
            "arm": arm,
            "q": state.q.tolist(),
            "qd": state.qd.tolist(),
            "time": state.time,
            "guard": why or "ok",
            "reference_check": ref_check,
            "reference_start": ref.evaluate(np.zeros(1))[0][0].tolist(),
        }
        return DeployOutput(None, summary, None, state)

    pspec = PolicySpec(
        name=config.controller,
        robot=arm,
        dt=config.loop.mpc_dt,
        horizon=config.loop.horizon,
        run_dir=config.run_dir,
        options=dict(config.options),
        factory=config.factory,
    )
    ff = make_feedforward(mode, pspec, spec.nq, policy)
    q_start = ref.evaluate(np.zeros(1))[0][0]
    say(f"starting {config.controller} ({mode} feed-forward)")
    t0 = time.perf_counter()
    ff.start(q_start)
    say(f"policy ready in {time.perf_counter() - t0:.1f} s; connecting to {robot.describe()}")
    setter = getattr(robot, "set_payload", None)
    try:
        with robot:
            start = time.perf_counter()
            result = run_loop(robot, ff, ref, nominal, config.loop, on_payload=setter)
            wall = time.perf_counter() - start
    finally:
        ff.close()
    summary = _write(
        out_dir, config, arm, trained, robot, ref, payload, nominal, result, wall, mode
    )
    if result.error is not None:
        raise result.error
    return DeployOutput(out_dir, summary, result)


def _write(
    out_dir: Path | None,
    config: DeployConfig,
    arm: str,
    trained: str | None,
    robot: Robot,
    ref: DeployReference,
    payload: Payload,
    nominal: NominalModel,
    result: LoopResult,
    wall: float,
    ff_mode: str,
) -> dict[str, Any]:
    mode = f"deploy-{robot.backend}"
    spec = nominal.spec
    gc = robot.gravity_compensated
    ep = episode_record(
        result,
        nominal,
        payload,
        gc,
        policy=config.controller,
        mode=mode,
        env_id=ref.env_id,
        traj_id=ref.traj_id,
        seed=ref.seed,
    )
    timing = loop_timing(result)
    deploy_info = {
        "robot": robot.describe(),
        "backend": robot.backend,
        "arm": arm,
        "trained_on": trained,
        "reference": ref.name,
        "duration_s": ref.duration,
        "feedforward": ff_mode,
        "payload_mass": payload.mass,
        "stop_reason": result.stop_reason,
        "completed": result.completed,
        "error": None if result.error is None else repr(result.error),
        "timing": timing,
        "gains": {"kp": list(config.loop.kp), "kd": list(config.loop.kd)},
        "safety": dataclasses.asdict(config.loop.safety),
    }
    deadline = config.loop.mpc_dt * 1e3
    per_episode = [episode_metrics(ep, not result.completed)] if ep is not None else []
    statuses: dict[str, int] = {}
    for st in result.statuses:
        if st:
            statuses[st] = statuses.get(st, 0) + 1
    total = result.samples["total_ms"]
    model = result.samples["model_ms"]
    summary: dict[str, Any] = {
        "format": "cadelac-eval-results",
        "version": 1,
        "cadelac_version": __version__,
        "controller": config.controller,
        "scenario": config.reference.split("/")[-1],
        "mode": mode,
        "robot": arm,
        "run_dir": config.run_dir,
        "config": config.to_dict(),
        "joint_names": list(spec.joint_names),
        "aggregate": aggregate(per_episode) if per_episode else {},
        "timing_ms": {
            "total": timing_stats(total[np.isfinite(total)], deadline),
            "model": timing_stats(model[np.isfinite(model)], deadline),
            "deadline_ms": deadline,
        },
        "solver_status": statuses,
        "wall_seconds": wall,
        "episodes": per_episode,
        "deploy": deploy_info,
    }
    if out_dir is None:
        return summary
    out_dir.mkdir(parents=True, exist_ok=True)
    attrs = DatasetAttrs(
        robot=arm,
        dt=config.loop.mpc_dt,
        joint_names=spec.joint_names,
        config=config.to_dict(),
        seed=config.seed,
        kind="deploy-log",
    )
    if ep is not None:
        write_log(out_dir / "episodes.h5", attrs, [ep], force=True)
    lr = loop_record(
        result, nominal, payload, gc, env_id=ref.env_id, traj_id=ref.traj_id, seed=ref.seed
    )
    if lr is not None:
        write_log(
            out_dir / "loop.h5", dataclasses.replace(attrs, dt=result.period), [lr], force=True
        )
    for name, obj in ((RESULTS_FILE, summary), (SUMMARY_FILE, deploy_info)):
        tmp = out_dir / (name + ".tmp")
        tmp.write_text(json.dumps(obj, indent=2, default=_json_default))
        os.replace(tmp, out_dir / name)
    return summary


def _json_default(v: Any) -> Any:
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, np.ndarray):
        return v.tolist()
    return str(v)
