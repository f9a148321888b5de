"""Reference files (.npz / .csv), scenarios, time scaling and the pre-run reference check."""

from pathlib import Path

import numpy as np
import pytest

from cadelac.deploy.reference import check_reference, load_reference, read_reference_file
from cadelac.deploy.runner import DeployConfig, _reference
from cadelac.deploy.safety import SafetyConfig, SafetyLimits
from cadelac.errors import ConfigError
from cadelac.robot import get_robot

SPEC = get_robot("panda")


def _path(tmp_path: Path) -> tuple[np.ndarray, np.ndarray]:
    t = np.linspace(0.0, 2.0, 21) + 5.0
    q = SPEC.q_home + 0.2 * np.sin(np.pi * (t - 5.0) / 2.0)[:, None]
    return t, q


def test_npz_and_csv_round_trip(tmp_path: Path) -> None:
    t, q = _path(tmp_path)
    np.savez(tmp_path / "r.npz", t=t, q=q)
    with (tmp_path / "r.csv").open("w") as f:
        f.write("t," + ",".join(SPEC.joint_names) + "\n")
        for ti, qi in zip(t, q, strict=True):
            f.write(",".join(f"{v:.12g}" for v in (ti, *qi)) + "\n")
    for name in ("r.npz", "r.csv"):
        tt, qq = read_reference_file(tmp_path / name, 7)
        np.testing.assert_allclose(tt, t - 5.0, atol=1e-9)
        np.testing.assert_allclose(qq, q, atol=1e-9)
        ref = load_reference(str(tmp_path / name), SPEC)
        assert ref.duration == pytest.approx(2.0)
        qs, qds, _ = ref.evaluate(np.array([0.0, 1.0, 2.0]))
        np.testing.assert_allclose(qs[1], SPEC.q_home + 0.2, atol=1e-3)
        np.testing.assert_allclose(qds[[0, 2]], 0.0, atol=1e-12)  # clamped spline: at rest


@pytest.mark.parametrize(
    "content", ["x,a\n1,2\n", "t,a,b,c,d,e,f,g\n0,1,2,3,4,5,6,7\n0,1,2,3,4,5,6,7\n", "t\n"]
)
def test_bad_csv_is_refused(tmp_path: Path, content: str) -> None:
    (tmp_path / "bad.csv").write_text(content)
    with pytest.raises(ConfigError):
        read_reference_file(tmp_path / "bad.csv", 7)


def test_unknown_source_and_bad_npz(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="scenario"):
        load_reference("nope", SPEC)
    np.savez(tmp_path / "x.npz", t=np.arange(3.0))
    with pytest.raises(ConfigError, match="'t' and 'q'"):
        load_reference(str(tmp_path / "x.npz"), SPEC)


def test_check_refuses_fast_or_out_of_range_references(tmp_path: Path) -> None:
    limits = SafetyLimits.for_robot(SPEC, SafetyConfig())
    t = np.linspace(0.0, 1.0, 11)
    q = np.tile(SPEC.q_home, (11, 1))
    q[:, 0] = np.linspace(0.0, SPEC.q_max[0], 11)  # ends on the hardware limit
    np.savez(tmp_path / "far.npz", t=t, q=q)
    with pytest.raises(ConfigError, match="guarded limit"):
        check_reference(load_reference(str(tmp_path / "far.npz"), SPEC), limits)
    q[:, 0] = np.linspace(0.0, 2.5, 11)  # 2.5 rad in 1 s: too fast
    np.savez(tmp_path / "fast.npz", t=t, q=q)
    with pytest.raises(ConfigError, match="rad/s"):
        check_reference(load_reference(str(tmp_path / "fast.npz"), SPEC), limits)
    # Played three times slower it is admissible.
    cfg = DeployConfig(reference=str(tmp_path / "fast.npz"), time_scale=3.0)
    slow = _reference(cfg, SPEC)
    assert slow.duration == pytest.approx(3.0)
    check_reference(slow, limits)


def test_scenario_episode_selection() -> None:
    ref = load_reference("pick-place", SPEC, duration=4.0)
    assert ref.name == "pick-place[0]" and ref.duration == 4.0
    with pytest.raises(ConfigError, match="episodes"):
        load_reference("pick-place", SPEC, episode=3)


def test_too_fast_reference_is_refused_with_the_time_scale_it_needs(tmp_path: Path) -> None:
    """Refused naming the scale that fits with 5 % headroom and the least one; both are
    admissible, a hair below the least is not. The check reports the peak, not the first
    sample over the guard (the issue's lemniscate: 2.069 rad/s at t = 0.695 s was its first
    sample over the 2.066 guard; its peak is 2.843 rad/s, 1.376x)."""
    from cadelac.deploy.reference import needed_time_scale, peak_speed

    limits = SafetyLimits.for_robot(SPEC, SafetyConfig())
    t = np.linspace(0.0, 0.8, 41)
    q = np.tile(SPEC.q_home, (t.size, 1))
    q[:, 2] += 0.6 * (1.0 - np.cos(np.pi * t / 0.8))  # peak 0.6 pi / 0.8 = 2.356 rad/s
    path = tmp_path / "fast.npz"
    np.savez(path, t=t, q=q)
    cfg = DeployConfig(controller="nominal", reference=str(path))
    r, j, _ = peak_speed(_reference(cfg, SPEC), limits)
    assert j == 2 and r > 1.0
    least, advised = needed_time_scale(r), needed_time_scale(r, headroom=0.95)
    assert least >= r and advised >= r / 0.95 and advised - r / 0.95 < 0.012
    with pytest.raises(
        ConfigError, match=rf"--time-scale {advised:g} \(it needs at least {least:g}"
    ):
        check_reference(_reference(cfg, SPEC), limits)
    for s in (least, advised):
        check_reference(_reference(DeployConfig(**{**vars(cfg), "time_scale": s}), SPEC), limits)
    with pytest.raises(ConfigError, match="rad/s"):
        check_reference(
            _reference(DeployConfig(**{**vars(cfg), "time_scale": least - 0.02}), SPEC), limits
        )
    # Played already 1.1x slower, the suggestion is still the total scale.
    with pytest.raises(ConfigError, match=rf"--time-scale {advised:g} "):
        check_reference(_reference(DeployConfig(**{**vars(cfg), "time_scale": 1.1}), SPEC), limits)


def test_fitting_time_scale_slows_only_what_is_too_fast() -> None:
    """No --time-scale: 1 for a reference at most 95 % of the guard, else the least scale
    that brings it there (the lemniscate today: 1.376x the guard, 1.45)."""
    from cadelac.deploy.reference import needed_time_scale, peak_speed
    from cadelac.deploy.runner import fitting_time_scale

    limits = SafetyLimits.for_robot(SPEC, SafetyConfig())
    for name in ("lemniscate", "pick-place", "chirp"):
        cfg = DeployConfig(controller="nominal", reference=name)
        r, _, _ = peak_speed(_reference(cfg, SPEC), limits)
        scale, why = fitting_time_scale(cfg)
        if r <= 0.95:
            assert (scale, why) == (1.0, None)
        else:
            assert scale == needed_time_scale(
                r, headroom=0.95
            ) and f"--time-scale {scale:g}" in str(why)
            check_reference(
                _reference(DeployConfig(**{**vars(cfg), "time_scale": scale}), SPEC), limits
            )


def test_default_lemniscate_deploy_stays_under_its_velocity_guard() -> None:
    """The CLI's default (no --time-scale) on the sim: the nominal MPC tracks the lemniscate
    at the fitted scale to its end and the measured speed stays under the guard (measured
    with today's lemniscate: at 1.38x, where the reference touches the guard, tracking
    overshoot tripped it; at the fitted 1.45x the peak was 1.974 rad/s against 2.066)."""
    from cadelac.deploy import deploy
    from cadelac.deploy.runner import fitting_time_scale

    base = DeployConfig(controller="nominal", realtime=False, feedforward="inline")
    scale, _ = fitting_time_scale(base)
    out = deploy(DeployConfig(**{**vars(base), "time_scale": scale}), None)
    res = out.result
    assert res is not None and res.completed, res.stop_reason if res else None
    limits = SafetyLimits.for_robot(SPEC, SafetyConfig())
    track = res.cycles["phase"] == 2
    assert np.all(np.abs(res.cycles["qd"][track]) < limits.qd_max)
