"""The fast subset of the ingest fuzz harness (bench/fuzz_ingest.py runs all of it): one
mutant of each kind beside a good recording, over an existing store. Whatever each does, no
traceback, no hang, no good file lost; rejections are one line naming the mutant."""

from __future__ import annotations

from pathlib import Path

import pytest

from bench.fuzz_ingest import catalogue, fuzz

FAST = ["bytes-truncate-chunked-0", "bytes-flip-plain-4", "layout-point_step_small",
        "layout-width_lies", "layout-bigendian", "nonfinite-cloud_all_nan",
        "nonfinite-pose_zero_q", "stamps-negative_sec", "stamps-log_time_max",
        "stamps-all_zero", "metadata-seed-0", "metadata-episode_id-5", "schema-empty-0",
        "sidecar-truncate", "rosbag2-truncate_storage", "rosbag2-no_metadata"]


def test_the_fast_subset_names_real_mutants():
    names = {m.name for m in catalogue(320)}
    assert set(FAST) <= names and len(names) == 320


@pytest.fixture(scope="module")
def outcomes(tiny_recording: Path, tmp_path_factory: pytest.TempPathFactory
             ) -> dict[str, tuple[str, str]]:
    """The fast subset's outcomes, from the session's tiny recording (the harness's own
    source: the tiny preset at seed 7)."""
    work = tmp_path_factory.mktemp("fuzz")
    return {m.name: (o, d) for m, o, d in fuzz(320, work=work, only=set(FAST),
                                               rig=tiny_recording)}


def test_no_traceback_hang_or_lost_good_file(outcomes):
    assert sorted(outcomes) == sorted(FAST)
    bad = {n: od for n, od in outcomes.items() if od[0] in ("traceback", "hang", "lost good")}
    assert not bad


@pytest.mark.parametrize("name", ["bytes-truncate-chunked-0", "stamps-negative_sec",
                                  "metadata-seed-0"])
def test_broken_files_are_rejected(outcomes, name: str):
    assert outcomes[name][0] == "rejected", outcomes[name]


def test_repairable_faults_are_repaired_not_garbage(outcomes):
    for name in ("nonfinite-pose_zero_q", "stamps-all_zero"):
        assert outcomes[name][0] in ("repaired", "unchanged"), (name, outcomes[name])


def test_the_harness_reports_garbage(tmp_path: Path):
    """The oracle is not a rubber stamp: a stored episode with a point the file never had is
    garbage."""
    import numpy as np

    from bench.fuzz_ingest import Truth, judge

    t = Truth(points={np.zeros(3, np.float32).tobytes()}, quaternions=[], wrenches=set(),
              tactile=set(), stamps=(0, 10**9), annotation=np.zeros((0, 3), np.float32),
              reference={})
    arrays = {"time_ns": np.array([5]), "values.points": np.ones((1, 1, 3), np.float32),
              "present.wrench": np.zeros(1, bool), "values.wrench": np.zeros((1, 6)),
              "present.rotation": np.zeros(1, bool), "values.rotation": np.zeros((1, 4)),
              "present.tactile": np.zeros(1, bool), "values.tactile": np.zeros((1, 2)),
              "contact_offsets": np.zeros(2, np.int64),
              "contact_values": np.zeros((0, 3), np.float32)}
    assert judge(arrays, t) == "points not in the unmutated file"
    arrays["values.points"] = np.zeros((1, 1, 3), np.float32)
    assert judge(arrays, t) is None
    arrays["values.points"][0, 0, 0] = np.nan
    assert judge(arrays, t) == "non-finite values.points"
