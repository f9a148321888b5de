"""Shared fixtures: the Panda spec and its nominal model are built once per session."""

from __future__ import annotations

import os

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
