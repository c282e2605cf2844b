"""Shared fixtures: small datasets made by the project itself, once per test session."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

# One torch thread per process, the tests' and every subprocess they start (which inherit
# it). `make test` runs one pytest-xdist worker per core; torch's default of one thread per
# core in each process would oversubscribe the cores, and on a small machine shared with
# other jobs its OpenMP threads spin against each other (on 2 cores: 12 min serially with
# the default, 7.5 min with two single-threaded workers). Set before any test imports torch.
os.environ["OMP_NUM_THREADS"] = "1"

TINY_SEED = 7


@pytest.fixture(scope="session")
def tiny_recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A folder recorded by the simulated rig with the ``tiny`` preset (read-only for tests)."""
    from record.sim import load_rig_config
    from record.sim.dataset import record_dataset

    out = tmp_path_factory.mktemp("tiny-recording")
    record_dataset(load_rig_config("tiny"), out, seed=TINY_SEED, preset="tiny")
    return out


STORE_SEED = 11
"""Split seed of the ``tiny_store`` fixture."""


@pytest.fixture(scope="session")
def tiny_store(tiny_recording: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The ``tiny_recording`` folder ingested with the default config (read-only for tests);
    returns the store root."""
    from ingest import ingest, load_ingest_config

    root = tmp_path_factory.mktemp("tiny-store") / "store"
    report = ingest([tiny_recording], root, load_ingest_config(), seed=STORE_SEED, workers=1)
    assert report.ok, report.failed
    return root


DEBUG_SEEDS = (0, 1)
"""Seeds of the ``debug_runs`` fixture."""


@pytest.fixture(scope="session")
def debug_runs(tiny_store: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """All four methods x ``DEBUG_SEEDS`` trained on ``tiny_store`` with the debug protocol
    (a few steps per epoch), as ``unic train`` lays them out (read-only for tests)."""
    from unic.config import METHODS, load_train_config
    from unic.train import train_runs

    out = tmp_path_factory.mktemp("debug-runs")
    train_runs(tiny_store, list(METHODS), list(DEBUG_SEEDS), out,
               load_train_config("tiny", overrides={"debug": True}))
    return out


@pytest.fixture(scope="module")
def run(debug_runs: Path) -> Path:
    """The debug-trained UNIC run (seed 0) of ``debug_runs``."""
    from unic.train import run_dir

    return run_dir(debug_runs, "unic", 0)


@pytest.fixture(scope="module")
def est(run: Path):
    """``run`` loaded as a robot program loads it (default backend, warmed up); one per test
    module, so that no module sees another's changes to it."""
    from unic.infer import ContactEstimator

    return ContactEstimator.load(run)


@pytest.fixture
def synthetic_episode():
    """Factory writing a small synthetic episode (MCAP + static sidecar) through
    ``record.writer``: ``write(folder, name, frames=5, mutate=None, topics=None,
    annotation=True) -> Path``.

    Clouds are 1,500 points inside the default crop box; every stream is stamped on a clean
    10 Hz grid (log time 2 ms later). ``mutate(role, k, message) -> message | None`` may
    alter message k of a role or drop it (None).
    """
    import zlib

    import numpy as np

    from record.annotation import ContactAnnotation, sidecar_path, write_annotation
    from record.writer import (
        EpisodeWriter,
        image_32fc2,
        pointcloud2,
        pose_stamped,
        wrench_stamped,
    )
    from store.contract import EpisodeInfo
    from store.modalities import role as role_spec

    def write(folder: Path, name: str, frames: int = 5, mutate=None, topics=None,
              annotation: bool = True) -> Path:
        rng = np.random.default_rng(zlib.crc32(name.encode()))
        info = EpisodeInfo(name, "block", "seen", "point", "table", "sim", 1)
        path = folder / f"{name}.mcap"
        t0 = 1_767_225_600_000_000_000
        builders = {
            "points": lambda s: pointcloud2(s, role_spec("points").frame_id, rng.uniform(
                [-0.1, -0.1, 0.3], [0.1, 0.1, 0.6], (1500, 3))),
            "ee_pose": lambda s: pose_stamped(s, "base_link", np.zeros(3),
                                              rng.normal(size=4)),
            "wrench": lambda s: wrench_stamped(s, "ft_sensor", rng.normal(size=3),
                                               rng.normal(size=3)),
            "tactile_left": lambda s: image_32fc2(s, "tactile_left", rng.normal(size=(7, 9, 2))),
            "tactile_right": lambda s: image_32fc2(s, "tactile_right",
                                                   rng.normal(size=(7, 9, 2))),
        }
        with EpisodeWriter(path, info, topics=topics) as writer:
            for k in range(frames):
                for role, build in builders.items():
                    stamp = t0 + k * 100_000_000
                    msg = build(stamp)
                    msg = mutate(role, k, msg) if mutate else msg
                    if msg is not None:
                        writer.write(role, msg, stamp + 2_000_000)
        if annotation:
            write_annotation(sidecar_path(path), ContactAnnotation(
                name, "block", "seen", "point", "table", points=np.array([[0.0, 0.0, 0.5]]),
                source="geometry"))  # the clouds are random: the point is on none of them
        return path

    return write


@pytest.fixture(scope="session")
def gel_episode() -> dict:
    """One rig episode with gel pictures on, per pad: the pictures in stamp order (the
    unloaded reference first) and the true marker fields (S, H, W, 2) mm of the loaded ones."""
    from bench.marker_tracking import episodes

    left, right = episodes(1, seed=0)
    return {"left": left, "right": right}
