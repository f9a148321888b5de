"""The figures' choices: the showcase episode, the context's principal components, colours."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np

from cadelac.report.figures import _pca, colour, showcase_episode


def _result(tmp_path: Path, controller: str, episodes: list[tuple[str, float, bool]]) -> Any:
    """What the choice reads of an :class:`~cadelac.results.EvalResults`."""
    d = tmp_path / controller
    d.mkdir()
    (d / "episodes.h5").write_bytes(b"")  # only its presence counts here
    eps = [SimpleNamespace(name=n, payload_mass=m, diverged=dv) for n, m, dv in episodes]
    return SimpleNamespace(controller=controller, directory=d, episodes=eps)


def test_the_showcase_is_the_heaviest_episode_every_controller_finished(tmp_path: Path) -> None:
    a = _result(tmp_path, "a", [("e1", 1.0, False), ("e2", 3.0, False), ("e3", 2.0, False)])
    b = _result(tmp_path, "b", [("e1", 1.0, False), ("e2", 3.0, True), ("e3", 2.0, False)])
    assert showcase_episode([a]) == "e2"
    assert showcase_episode([a, b]) == "e3"  # b diverged in e2: not comparable there
    # Equal masses: the first, so a report is reproducible.
    c = _result(tmp_path, "c", [("e1", 2.0, False), ("e2", 2.0, False)])
    assert showcase_episode([c]) == "e1"


def test_principal_components_of_the_context() -> None:
    rng = np.random.default_rng(0)
    # z varies along one direction 10x more than along another, and not at all elsewhere.
    d1, d2 = np.eye(4)[1], np.eye(4)[3]
    z = 5.0 + np.outer(rng.normal(size=500) * 10, d1) + np.outer(rng.normal(size=500), d2)
    mean, comps, ratio = _pca(z, 3)
    np.testing.assert_allclose(mean, z.mean(axis=0))
    np.testing.assert_allclose(np.abs(comps[0]), d1, atol=1e-2)
    np.testing.assert_allclose(np.abs(comps[1]), d2, atol=1e-2)
    assert ratio[0] > 0.98 and ratio[2] < 1e-12
    assert comps.shape == (3, 4)


def test_each_controller_keeps_its_colour() -> None:
    names = ["nominal", "ekf-paper", "ekf", "rls", "lqr", "cadelac", "oracle"]
    assert len({colour(n) for n in names}) == len(names)
    assert colour("cadelac") == colour("cadelac") and colour("mine").startswith("C")
