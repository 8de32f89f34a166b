"""Shared fixtures: the packaged configurations and small builders."""

from __future__ import annotations

import numpy as np
import pytest
from mavclient import ScriptedClient

from madrc_offboard.config import Config, controller_params, load_config, packaged_config_path


@pytest.fixture(scope="session")
def default_config() -> Config:
    return load_config(None)


@pytest.fixture(scope="session")
def paper_config() -> Config:
    return load_config(packaged_config_path("paper-simulation.yaml"))


@pytest.fixture
def default_params(default_config):
    return controller_params(default_config)


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)


@pytest.fixture
def client():
    """A scripted MAVLink client (tests/mavclient.py) for an emulator test, closed after."""
    c = ScriptedClient()
    yield c
    c.close()


@pytest.fixture
def vehicles(tmp_path):
    """Start emulators for a daemon's vehicles (``Emulator``'s arguments); all stopped
    at the end of the test."""
    from services import Emulator

    started = []

    def start(name, *flags, **options):
        emulator = Emulator(tmp_path, name, *flags, **options)
        started.append(emulator)
        return emulator

    yield start
    for emulator in started:
        emulator.stop()
