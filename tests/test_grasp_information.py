"""bench.grasp_information on the test suite's simulated store: the grasps it rebuilds from the
recording are the recorder's (the geometry places the table contacts from them), and a
recording that did not make the store is refused."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from bench.grasp_information import grasps, recording_of, table_geometry
from bench.signal_information import contact_task
from record.sim.dataset import MANIFEST
from store import open_store
from store.errors import DataError


def _geometry_error(store, frames, task, grasp) -> np.ndarray:
    """Distance (mm) between the geometric and the annotated contact point, table frames."""
    geometry = table_geometry(store, frames, task, grasp)
    table = ~np.isnan(geometry[:, 0])
    return np.linalg.norm(geometry[table] - task.target[table], axis=1) * 1e3


def test_rebuilt_grasps_place_the_table_contacts(tiny_store: Path, tiny_recording: Path) -> None:
    store = open_store(tiny_store)
    assert recording_of(store, None) == tiny_recording  # found from the store's sources
    grasp = grasps(store, tiny_recording)
    assert set(grasp) == set(store.episodes["episode_id"])
    for rot, pos in grasp.values():
        np.testing.assert_allclose(rot @ rot.T, np.eye(3), atol=1e-9)
        assert pos.shape == (3,)
    frames = store.frames()
    task = contact_task(frames)
    assert task.frame == "gripper"
    error = _geometry_error(store, frames, task, grasp)
    assert len(error) >= 4  # the tiny preset records table contacts
    # the annotation picks a few points of the support set; its centroid is the set's within
    # a few mm (3 mm mean on the bench store)
    assert np.median(error) < 5.0
    # the same with the grasps dealt to the wrong episodes: the geometry needs the real ones
    ids = sorted(grasp)
    shuffled = {e: grasp[ids[(i + 1) % len(ids)]] for i, e in enumerate(ids)}
    assert np.median(_geometry_error(store, frames, task, shuffled)) > 4 * np.median(error)


def test_another_recordings_manifest_is_refused(tiny_store: Path, tiny_recording: Path,
                                                tmp_path: Path) -> None:
    manifest = json.loads((tiny_recording / MANIFEST).read_text())
    (tmp_path / MANIFEST).write_text(json.dumps({**manifest, "seed": manifest["seed"] + 1}))
    with pytest.raises(DataError, match=rf"{MANIFEST}: its plan does not rebuild episode"):
        grasps(open_store(tiny_store), tmp_path)
    (tmp_path / MANIFEST).write_text("{")
    with pytest.raises(DataError, match="not a readable recording manifest"):
        grasps(open_store(tiny_store), tmp_path)
