"""Shared fixtures: the Panda spec and its nominal model are built once per session."""

from __future__ import annotations

import pytest

from cadelac.robot import NominalModel, RobotSpec, get_robot


@pytest.fixture(scope="session")
def panda_spec() -> RobotSpec:
    return get_robot("panda")


@pytest.fixture(scope="session")
def panda_nominal(panda_spec: RobotSpec) -> NominalModel:
    return NominalModel(panda_spec)
