"""``deploy``: a controller on a robot backend, end to end.

Resolve the arm (``--arm``, else the backend's: FR3 for pylibfranka/franky, Panda for
panda-py; else the run's), refuse a run trained for another arm, load and check the
reference, ask before commanding a non-loopback robot, start the feed-forward worker, run
the 1 kHz loop and write the logs (:mod:`cadelac.deploy.logs`).
"""

from __future__ import annotations

import dataclasses
import importlib
import json
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from cadelac import __version__
from cadelac.config import bounded, check_fields, to_plain
from cadelac.deploy.feedforward import PolicySpec, make_feedforward
from cadelac.deploy.logs import episode_record, loop_record, loop_timing
from cadelac.deploy.loop import LoopConfig, LoopResult, run_loop
from cadelac.deploy.reference import (
    VELOCITY_HEADROOM,
    DeployReference,
    check_reference,
    load_reference,
    needed_time_scale,
    peak_speed,
)
from cadelac.deploy.robots import (
    DEFAULT_ARM,
    Robot,
    RobotState,
    is_loopback,
    make_robot,
    parse_robot_url,
)
from cadelac.deploy.safety import SafetyLimits, StateGuard
from cadelac.deploy.sim_channel import (
    PayloadSender,
    SimControl,
    check_payload,
    parse_control_address,
)
from cadelac.errors import CadelacError, ConfigError, RunDirError
from cadelac.io import DatasetAttrs, write_log
from cadelac.io.atomic import write_text_atomic
from cadelac.io.paths import check_output_dir
from cadelac.io.rundir import trained_robot
from cadelac.policies import check_option_names, check_policy_options, policy_class
from cadelac.results import (
    RESULTS_FILE,
    RESULTS_FORMAT,
    RESULTS_VERSION,
    EvalResults,
    Timing,
    aggregate,
    episode_metrics,
    timing_stats,
)
from cadelac.results import summary as interval_summary
from cadelac.robot import NominalModel, get_robot
from cadelac.robot.payload import NO_PAYLOAD, Payload
from cadelac.sim.world import SimConfig, World

SUMMARY_FILE = "deploy_summary.json"


class DeployAborted(CadelacError):
    """The operator declined, or the deploy stopped before completing the reference."""


MAX_DURATION = 3600.0  # [s] of reference per deploy
MAX_TIME_SCALE = 100.0
MAX_PAYLOAD_MASS = 10.0  # [kg]: beyond any Franka's rated 3 kg, room for sim experiments
MAX_PAYLOAD_COM = 0.5  # [m] from the flange, per axis
RESULT_FILES = (RESULTS_FILE, SUMMARY_FILE, "episodes.h5", "loop.h5")


@dataclass(frozen=True)
class DeployConfig:
    """One deploy.

    Every field is checked at construction (:func:`~cadelac.config.check_fields`: types,
    finite numbers, ranges), then the robot URL, the feed-forward mode and the payload.

    Attributes:
        robot: ``sim``, ``pylibfranka://HOST``, ``franky://HOST``, ``panda-py://HOST``.
        controller: registered policy name.
        run_dir: trained run (learned controllers).
        arm: registered arm whose nominal model is used (default: from the backend / run).
        trained_on: the arm a run was trained for when its config does not record it.
        reference: scenario name or reference file.
        episode: which episode of the scenario, in [0, 10000].
        duration: seconds of the reference to track, in (0, 3600] (default: all of it).
        time_scale: play the reference this many times slower, in [1, 100].
        seed: scenario seed, in [0, 2³² - 1].
        feedforward: ``process``, ``thread`` or ``inline`` (default: inline for a
            non-real-time sim, else process).
        realtime: pace the sim backend to wall time.
        world: ``"realistic"`` (default): the nominal model carries the arm's known rotor
            inertia, and the sim backend simulates armature, friction, limits and sensor
            noise (:class:`~cadelac.sim.SimConfig`); ``"ideal"``: neither (the old world).
        payload: ``(mass [kg], (x, y, z) [m])`` attached in the sim backend and recorded in
            the logs, mass in [0, 10] kg, centre of mass within 0.5 m of the flange per axis
            (default: the scenario's payload for sim, none for a real robot unless given).
        dry_run: connect and read the state only.
        loop: loop, gains and safety settings.
        options: policy options (checked against the ones the policy declares before it
            starts).
        factory: ``module:callable`` policy factory (overrides the registry).
        sim_control: ``HOST:PORT`` of a ``cadelac sim-server``'s control channel (loopback
            only, with a network backend on loopback): the world's payload is read from it
            at the start (or set to ``payload`` when given) and changed through it at the
            reference's payload events, which the loop fires during tracking. The robot's
            model is never told (no ``setLoad``).
    """

    robot: str = "sim"
    controller: str = "cadelac"
    run_dir: str | None = None
    arm: str | None = None
    trained_on: str | None = None
    reference: str = "lemniscate"
    episode: int = bounded(0, ge=0, le=10_000)
    duration: float | None = bounded(None, gt=0.0, le=MAX_DURATION)
    time_scale: float = bounded(1.0, ge=1.0, le=MAX_TIME_SCALE)
    seed: int = bounded(1, ge=0, le=2**32 - 1)
    feedforward: str | None = None
    realtime: bool = True
    world: World = "realistic"
    payload: tuple[float, tuple[float, float, float]] | None = None
    dry_run: bool = False
    loop: LoopConfig = field(default_factory=LoopConfig)
    options: dict[str, Any] = field(default_factory=dict)
    factory: str | None = None
    sim_control: str | None = None

    def __post_init__(self) -> None:
        check_fields(self)
        url = parse_robot_url(self.robot)
        if self.sim_control is not None:
            parse_control_address(self.sim_control)
            if url.backend == "sim" or not is_loopback(url.host):
                raise ConfigError(
                    "sim_control needs a network backend on loopback (a simulator), got "
                    f"--robot {self.robot}"
                )
        if self.feedforward not in (None, "process", "thread", "inline"):
            raise ConfigError(
                f"feedforward must be process, thread or inline, got {self.feedforward!r}"
            )
        if self.payload is not None:
            mass, com = self.payload
            if not 0.0 <= mass <= MAX_PAYLOAD_MASS:
                raise ConfigError(
                    f"payload mass must be in [0, {MAX_PAYLOAD_MASS:g}] kg, got {mass:g}"
                )
            if any(abs(c) > MAX_PAYLOAD_COM for c in com):
                raise ConfigError(
                    f"payload centre of mass must lie within {MAX_PAYLOAD_COM:g} m of the flange "
                    f"per axis, got {list(com)}"
                )
        if any(not isinstance(k, str) for k in self.options):
            raise ConfigError("policy option names must be text")

    def to_dict(self) -> dict[str, Any]:
        """The config as plain JSON data (tuples as lists).

        Raises:
            ConfigError: a value (a policy option) that JSON cannot represent exactly.
        """
        plain = to_plain(self)
        try:
            return json.loads(json.dumps(plain, allow_nan=False))
        except (TypeError, ValueError) as exc:
            where = _unstorable(plain, "")
            raise ConfigError(
                f"the deploy config cannot be saved as JSON: {where or exc}"
            ) from None


def _unstorable(value: Any, path: str) -> str | None:
    """Where in plain data a value JSON cannot hold exactly is (``"options.x is NaN"``)."""
    if isinstance(value, Mapping):
        for k, v in value.items():
            found = _unstorable(v, f"{path}.{k}" if path else str(k))
            if found:
                return found
        return None
    if isinstance(value, list | tuple):
        for i, v in enumerate(value):
            found = _unstorable(v, f"{path}[{i}]")
            if found:
                return found
        return None
    if isinstance(value, float) and not np.isfinite(value):
        return f"{path} is {value}"
    if value is None or isinstance(value, str | int | float | bool):
        return None
    return f"{path} is a {type(value).__name__}"


@dataclass
class DeployOutput:
    out_dir: Path | None
    summary: dict[str, Any]
    result: LoopResult | None
    state: RobotState | None = None
    write_errors: list[str] = field(default_factory=list)  # logs that could not be written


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
            time_scale=config.time_scale,
        )
    return ref


def fitting_time_scale(config: DeployConfig) -> tuple[float, str | None]:
    """The time scale a deploy with no ``--time-scale`` uses: 1 when the reference's peak
    speed is at most :data:`~cadelac.deploy.reference.VELOCITY_HEADROOM` of the velocity
    guard, else the least scale that brings it there, with a line saying so.

    The peak is taken over the reference's first ``config.duration`` seconds at scale 1, a
    superset of what any slower play tracks, so the scale is never too small. An explicit
    ``time_scale`` is never changed: :func:`deploy` refuses it when it is too fast.
    """
    spec = get_robot(resolve_arm(config))
    limits = SafetyLimits.for_robot(spec, config.loop.safety)
    ref = _reference(dataclasses.replace(config, time_scale=1.0), spec)
    r, j, t = peak_speed(ref, limits)
    if r <= VELOCITY_HEADROOM:
        return 1.0, None
    if not np.isfinite(r):
        raise ConfigError(f"reference {ref.name}: non-finite velocities")
    s = needed_time_scale(r, 1.0, VELOCITY_HEADROOM)
    if s > MAX_TIME_SCALE:
        raise ConfigError(
            f"reference {ref.name} would need --time-scale {s:g} (above {MAX_TIME_SCALE:g}) to "
            "stay under the velocity guard"
        )
    return s, (
        f"{ref.name} peaks at {r * limits.qd_max[j]:.3f} rad/s on joint {j + 1} "
        f"(t = {t:.3f} s), {r:.3f}x the {limits.qd_max[j]:.3f} rad/s velocity guard: playing it "
        f"{s:g}x slower (--time-scale {s:g}); pass --time-scale to choose"
    )


# --------------------------------------------------------------------------- pre-flight


def check_out_dir(out_dir: Path, *, force: bool) -> None:
    """Refuse an output directory the logs could not be written to, before anything moves.

    ``out_dir`` must be a directory or not exist yet; without ``force`` it must not hold a
    previous deploy's results; it (or, when it does not exist yet, its nearest existing
    parent) must accept a new file. That is tried, not inferred from permission bits (root,
    ACLs, read-only mounts), and the probe is removed: nothing is left behind when the
    deploy is then declined.

    Raises:
        RunDirError: a file in the way, existing results without ``force``, not writable.
    """
    try:
        check_output_dir(out_dir)  # kind and writability, as for every command's output
    except ConfigError as exc:
        raise RunDirError(f"cannot write the deploy logs: {exc}") from None
    if out_dir.is_dir() and not force:
        held = [n for n in RESULT_FILES if (out_dir / n).exists()]
        if held:
            raise RunDirError(
                f"{out_dir} already holds {', '.join(held)}; pass --force or another --out"
            )


def check_policy(config: DeployConfig) -> None:
    """Refuse, before the policy starts, what would make its worker fail at start.

    * an unknown controller name (the registry's list), a ``--factory`` that does not
      import or is not callable;
    * options the policy does not declare in its ``OPTIONS`` (a factory may list its own
      in an ``OPTIONS`` attribute, else its options are not checked), and option values it
      refuses (:meth:`~cadelac.policies.Policy.check_options` for the loop's ``mpc_dt`` and
      ``horizon``; see :func:`~cadelac.policies.check_policy_options`);
    * a diagnosis that needs the true payload (:meth:`~cadelac.policies.Policy.uses_true_payload`:
      cadelac's ``context=payload``), which no deploy tells a policy;
    * a controller built from a trained run (``NEEDS_RUN``: cadelac): a ``--run``
      directory with a best checkpoint.

    Raises:
        ConfigError, RunDirError: one line naming the problem and, for keys, the valid ones.
    """
    opts = config.options
    if config.factory:
        module, _, attr = config.factory.partition(":")
        if not module or not attr:
            raise ConfigError(f"policy factory must be 'module:callable', got {config.factory!r}")
        try:
            obj = getattr(importlib.import_module(module), attr)
        except (ImportError, AttributeError) as exc:
            raise ConfigError(f"cannot load the policy factory {config.factory!r}: {exc}") from None
        if not callable(obj):
            raise ConfigError(f"policy factory {config.factory!r} is not callable")
        names = getattr(obj, "OPTIONS", None)
        if names is not None:
            check_option_names(config.controller, opts, tuple(names))
        return
    check_policy_options(
        config.controller, opts, dt=config.loop.mpc_dt, horizon=config.loop.horizon
    )
    if policy_class(config.controller).uses_true_payload(opts):
        raise ConfigError(
            f"these --option values make {config.controller} a diagnosis that needs the "
            "simulator's true payload, which deploy never tells a policy; use it with "
            "cadelac eval"
        )
    if policy_class(config.controller).NEEDS_RUN:
        if not config.run_dir:
            raise ConfigError(f"the {config.controller} controller needs --run DIR (a trained run)")
        from cadelac.io.rundir import RunDir

        RunDir.open(config.run_dir).checkpoint_path("best")


def _log_attrs(config: DeployConfig, arm: str, spec: Any) -> DatasetAttrs:
    """The logs' file attributes, built before the run: this is where a config that cannot
    be stored (JSON) is refused, not after the motion."""
    try:
        yaml.safe_dump(to_plain(config))
    except yaml.YAMLError as exc:
        raise ConfigError(f"the deploy config cannot be saved as YAML: {exc}") from None
    try:
        return DatasetAttrs(
            robot=arm,
            dt=config.loop.mpc_dt,
            joint_names=spec.joint_names,
            config=config.to_dict(),
            seed=config.seed,
            kind="deploy-log",
        )
    except CadelacError as exc:
        raise ConfigError(f"the deploy config cannot be stored with the logs: {exc}") from None


# --------------------------------------------------------------------------- the deploy


def deploy(
    config: DeployConfig,
    out_dir: Path | None,
    *,
    confirm: Callable[[str], bool] | None = None,
    force: bool = False,
    robot: Robot | None = None,
    policy: Any = None,
    on_status: Callable[[str], None] | None = None,
    raise_on_error: bool = True,
) -> DeployOutput:
    """Run one deploy; write its logs into ``out_dir`` (not for a dry run).

    Everything that can be checked is checked before the policy starts and before anything
    connects: the config (at construction), the arm and the run, the reference against the
    guards, the output directory (:func:`check_out_dir`), that the config can be stored,
    the controller and its options (:func:`check_policy`), the MPC period against the
    backend's cycle, and the operator's confirmation for a robot that is not on loopback.

    Args:
        confirm: asked before commanding a robot that is not on loopback; the deploy aborts
            unless it returns True (None: refuse such robots).
        robot: an already built backend (tests), instead of one from ``config.robot``.
        policy: an already built policy (thread/inline feed-forward only).
        raise_on_error: re-raise an exception that ended the loop (after the robot stopped
            and the logs were written) and raise when the logs could not be written; with
            False both are only reported in the output (``result.error``,
            ``write_errors``), for a caller that shows them itself (the CLI).

    Raises:
        DeployAborted: the operator declined; RunDirError, ConfigError: bad inputs;
        FeedForwardError: the policy failed to start (one line; the worker's traceback is
        in its ``details``). The loop's stop reason is in the summary.
    """
    say = on_status or (lambda msg: None)
    url = parse_robot_url(config.robot)
    arm = resolve_arm(config)
    spec = get_robot(arm)
    nominal = NominalModel.for_world(spec, config.world)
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
    elif url.backend == "sim":
        payload = ref.payload
    else:
        payload = NO_PAYLOAD
    if not config.dry_run:
        if out_dir is not None:
            check_out_dir(out_dir, force=force)
        if policy is None:  # a policy object handed in is already built
            check_policy(config)
        attrs = _log_attrs(config, arm, spec)
    if not config.dry_run and url.host and not is_loopback(url.host):
        question = (
            f"Command the {arm} at {url.host} ({url.backend}) with {config.controller} on "
            f"{ref.name} for {ref.duration:.1f} s? Keep the user stop in reach."
        )
        if confirm is None or not confirm(question):
            raise DeployAborted("not confirmed; nothing was commanded")

    if not config.dry_run:
        # Every backend runs Robot.period (1 ms); checked again against the built one below.
        config.loop.check_for(spec.nq, robot.period if robot is not None else Robot.period)
    if robot is None:
        opts: dict[str, Any] = {}
        if url.backend == "sim":
            opts = {
                "realtime": config.realtime,
                "payload": payload,
                "sim_config": SimConfig(world=config.world),
            }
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

    config.loop.check_for(spec.nq, robot.period)
    pspec = PolicySpec(
        name=config.controller,
        robot=arm,
        dt=config.loop.mpc_dt,
        horizon=config.loop.horizon,
        run_dir=config.run_dir,
        options=dict(config.options),
        factory=config.factory,
        world=config.world,
    )
    sender: PayloadSender | None = None
    if config.sim_control:
        sender, payload = _sim_payload_sender(config, payload)
        say(f"sim-server {config.sim_control}: payload {payload.mass:g} kg at {list(payload.com)}")
    try:
        ff = make_feedforward(mode, pspec, spec.nq, policy)
        q_start = ref.evaluate(np.zeros(1))[0][0]
        say(f"starting {config.controller} ({mode} feed-forward)")
        t0 = time.perf_counter()
        ff.start(q_start)
        say(f"policy ready in {time.perf_counter() - t0:.1f} s; connecting to {robot.describe()}")
        setter: Callable[[Payload], None] | None = (
            sender if sender is not None else getattr(robot, "set_payload", None)
        )
        try:
            with robot:
                start = time.perf_counter()
                result = run_loop(robot, ff, ref, nominal, config.loop, on_payload=setter)
                wall = time.perf_counter() - start
        finally:
            ff.close()
    finally:
        if sender is not None:
            sender.close()
            sender.control.close()
    write_errors: list[str] = []
    summary = _write(
        out_dir,
        attrs,
        config,
        arm,
        trained,
        robot,
        ref,
        payload,
        nominal,
        result,
        wall,
        mode,
        write_errors,
        events_applied=setter is not None,
        sender=sender,
    )
    output = DeployOutput(out_dir, summary, result, write_errors=write_errors)
    if raise_on_error:
        if result.error is not None:
            raise result.error
        if write_errors:
            raise RunDirError(
                f"the deploy ended ({result.stop_reason}) but its logs were not all written: "
                + "; ".join(write_errors)
            )
    return output


def _write(
    out_dir: Path | None,
    attrs: DatasetAttrs,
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
    errors: list[str],
    *,
    events_applied: bool = False,
    sender: PayloadSender | None = None,
) -> dict[str, Any]:
    """The results summary; with ``out_dir`` also the logs, each written on its own so that
    a failure of one (appended to ``errors``) loses neither the others nor the stop reason.
    The JSON results come first: they hold the stop reason."""
    mode = f"deploy-{robot.backend}"
    spec = nominal.spec
    gc = robot.gravity_compensated

    def attempt(what: str, fn: Callable[[], Any]) -> Any:
        try:
            return fn()
        except Exception as exc:  # a log that fails must not hide why the deploy stopped
            errors.append(f"{what}: {type(exc).__name__}: {exc}")
            return None

    ep = attempt(
        "episode record",
        lambda: episode_record(
            result,
            nominal,
            payload,
            gc,
            policy=config.controller,
            mode=mode,
            env_id=ref.env_id,
            traj_id=ref.traj_id,
            seed=ref.seed,
            events=ref.events if events_applied else (),
        ),
    )
    timing = attempt("loop timing", lambda: loop_timing(result)) or {}
    deploy_info = {
        "robot": robot.describe(),
        "backend": robot.backend,
        "arm": arm,
        "trained_on": trained,
        "reference": ref.name,
        "time_scale": ref.time_scale,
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
    if sender is not None:
        deploy_info["sim_server"] = {
            "control": config.sim_control,
            "initial_payload": {"mass": payload.mass, "com": list(payload.com)},
            "payload_changes": sender.record(),
        }
    deadline = config.loop.mpc_dt * 1e3
    per_episode = (
        attempt("episode metrics", lambda: [episode_metrics(ep, not result.completed)])
        if ep is not None
        else None
    ) or []
    statuses: dict[str, int] = {}
    for st in result.statuses:
        if st:
            statuses[st] = statuses.get(st, 0) + 1
    total = result.samples["total_ms"]
    model = result.samples["model_ms"]
    timing_ms = Timing(
        timing_stats(total[np.isfinite(total)], deadline),
        timing_stats(model[np.isfinite(model)], deadline),
        deadline,
    )
    scenario = _scenario_label(config, payload, sender is not None)
    results: EvalResults | None = None
    if per_episode:
        results = attempt(
            "results",
            lambda: EvalResults(
                controller=config.controller,
                scenario=scenario,
                mode=mode,
                robot=arm,
                run_dir=config.run_dir,
                config=dict(attrs.config),
                joint_names=tuple(spec.joint_names),
                aggregate=aggregate(per_episode),
                intervals=interval_summary(per_episode),
                timing=timing_ms,
                solver_status=statuses,
                wall_seconds=wall,
                episodes=tuple(per_episode),
                cadelac_version=__version__,
                extra={"deploy": deploy_info},
            ),
        )
    if results is not None:
        summary = results.to_json()
    else:
        # No scored episode (the loop stopped before tracking, or scoring failed): the file
        # keeps the stop reason and the timings; compare refuses it (no aggregate).
        summary = {
            "format": RESULTS_FORMAT,
            "version": RESULTS_VERSION,
            "cadelac_version": __version__,
            "controller": config.controller,
            "scenario": scenario,
            "mode": mode,
            "robot": arm,
            "run_dir": config.run_dir,
            "config": attrs.config,
            "joint_names": list(spec.joint_names),
            "aggregate": {},
            "intervals": None,
            "timing_ms": timing_ms.to_json(),
            "solver_status": statuses,
            "wall_seconds": wall,
            "episodes": [],
            "deploy": deploy_info,
        }
    if out_dir is None:
        return summary

    def write_json() -> None:
        out_dir.mkdir(parents=True, exist_ok=True)
        for name, obj in ((RESULTS_FILE, summary), (SUMMARY_FILE, deploy_info)):
            text = json.dumps(obj, indent=2, default=_json_default)
            write_text_atomic(out_dir / name, text, hidden=True, error=RunDirError)

    attempt(f"{out_dir / RESULTS_FILE}", write_json)
    if ep is not None:
        attempt(
            str(out_dir / "episodes.h5"),
            lambda: write_log(out_dir / "episodes.h5", attrs, [ep], force=True),
        )
    lr = attempt(
        "loop record",
        lambda: loop_record(
            result, nominal, payload, gc, env_id=ref.env_id, traj_id=ref.traj_id, seed=ref.seed
        ),
    )
    if lr is not None:
        attempt(
            str(out_dir / "loop.h5"),
            lambda: write_log(
                out_dir / "loop.h5", dataclasses.replace(attrs, dt=result.period), [lr], force=True
            ),
        )
    return summary


def _scenario_label(config: DeployConfig, payload: Payload, from_sim_server: bool) -> str:
    """The results' scenario: the reference's name, with ``-<m>kg`` when the payload was
    chosen outside the scenario (``payload`` given, or read from a sim server) and is not
    empty, so that one controller's deploys at several payloads are separate rows for
    ``compare`` (``lemniscate-2.3kg``)."""
    name = config.reference.split("/")[-1]
    if payload.mass > 0.0 and (config.payload is not None or from_sim_server):
        name += f"-{payload.mass:g}kg"
    return name


def _sim_payload_sender(config: DeployConfig, payload: Payload) -> tuple[PayloadSender, Payload]:
    """Connect to the sim server's control channel; set ``config.payload`` there when given,
    else read the world's payload (which the logs then record).

    Raises:
        SimChannelError: no server there, or it refused the payload.
    """
    assert config.sim_control is not None
    control = SimControl(*parse_control_address(config.sim_control))
    try:
        state = control.set_payload(payload) if config.payload is not None else control.get()
        initial = check_payload(state["mass"], state["com"])
    except BaseException:
        control.close()
        raise
    return PayloadSender(control), initial


def _json_default(v: Any) -> Any:
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, np.ndarray):
        return v.tolist()
    return str(v)
