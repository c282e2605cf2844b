"""Shared fixtures: small datasets made by the project itself, once per test session."""

from __future__ import annotations

from pathlib import Path

import pytest

TINY_SEED = 7


@pytest.fixture(scope="session")
def tiny_recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A folder recorded by the simulated rig with the ``tiny`` preset (read-only for tests)."""
    from record import load_rig_config
    from record.sim.dataset import record_dataset

    out = tmp_path_factory.mktemp("tiny-recording")
    record_dataset(load_rig_config("tiny"), out, seed=TINY_SEED, preset="tiny")
    return out
