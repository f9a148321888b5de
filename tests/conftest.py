"""Shared fixtures: the Panda spec and its nominal model are built once per session."""

from __future__ import annotations

import os
from collections.abc import Iterator

import pytest

# rich reads the terminal width once, when a Console is built (at CLI import): give the
# CliRunner tests a wide one so tables and long tmp paths are not wrapped mid-word.
os.environ.setdefault("COLUMNS", "200")

from cadelac.robot import NominalModel, RobotSpec, get_robot


@pytest.fixture(scope="session")
def panda_spec() -> RobotSpec:
    return get_robot("panda")


@pytest.fixture(scope="session")
def panda_nominal(panda_spec: RobotSpec) -> NominalModel:
    return NominalModel(panda_spec)


@pytest.fixture(scope="session")
def ray_local() -> Iterator[object]:
    """One local Ray instance of 2 CPUs for the whole session (its start-up takes seconds on
    two cores); a Ray executor finds it running and uses it as it is."""
    ray = pytest.importorskip(
        "ray", reason="the ray extra is not installed (make test installs it)"
    )
    import logging

    from cadelac.executors.worker import WORKER_ENV

    # Ray's workers import tasks by module: the tests' own (executor_tasks) from here.
    here = os.path.dirname(os.path.abspath(__file__))
    path = os.pathsep.join(p for p in (here, os.environ.get("PYTHONPATH", "")) if p)
    ray.init(
        address="local",
        num_cpus=2,
        include_dashboard=False,
        log_to_driver=False,
        logging_level=logging.ERROR,
        runtime_env={"env_vars": {**WORKER_ENV, "PYTHONPATH": path}},
    )
    yield ray
    ray.shutdown()
