"""Recording faults: bad sidecars and metadata, bad folders, seeds and camera ranges, and
episode worlds that cannot be built. Each is one error naming the file or the episode."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from record.annotation import ContactAnnotation, read_annotation, write_annotation
from record.sim import load_rig_config, rig
from record.sim.contact import BuildError
from record.sim.dataset import MANIFEST, record_dataset
from record.sim.rig import BUILD_ATTEMPTS, plan_episodes, simulate_episode
from store.atomic import temp_sibling
from store.contract import EpisodeInfo
from store.errors import ConfigError, DataError
from tests.conftest import TINY_SEED

REAL_BUILD = rig.build_scenario


def _sidecar(folder: Path, changes: dict, points: np.ndarray | None = None) -> Path:
    """A sidecar written by ``write_annotation``, then with ``changes`` to its JSON fields."""
    path = folder / "x.contacts.json"
    write_annotation(path, ContactAnnotation(
        "x", "block", "seen", "point", "table",
        points=np.array([[0.0, 0.0, 0.5]]) if points is None else points))
    path.write_text(json.dumps(json.loads(path.read_text()) | changes))
    return path


def _one_line_data_error(path: Path, problem: str) -> None:
    with pytest.raises(DataError) as exc:
        read_annotation(path)
    message = str(exc.value)
    assert message.startswith(f"{path}: ") and "\n" not in message
    assert problem in message, message


@pytest.mark.parametrize(("changes", "problem"), [
    ({"points": [0.0, 0.0, 0.5]}, "points[0] must be an [x, y, z] triple, got 0.0"),
    ({"points": [[0.0, 0.5], [0.1, 0.2]]}, "points[0] must be an [x, y, z] triple"),
    ({"points": [[[0.0, 0.0, 0.5]]]}, "points[0] must be an [x, y, z] triple"),
    ({"contact_kind": "none"}, "disagree on contact"),
    ({"contact_surface": "none"}, "disagree on contact"),
    ({"object_set": "novel"}, "object_set 'novel' is not one of"),
])
def test_bad_sidecar_content_is_one_error_naming_the_file(tmp_path: Path, changes: dict,
                                                          problem: str):
    _one_line_data_error(_sidecar(tmp_path, changes), problem)


@pytest.mark.parametrize("text", ["[1, 2, 3]", '"points"', "3", "null"])
def test_sidecar_that_is_not_a_json_object(tmp_path: Path, text: str):
    path = tmp_path / "x.contacts.json"
    path.write_text(text)
    _one_line_data_error(path, "not a JSON object")


def test_unreadable_sidecar_is_one_error(tmp_path: Path):
    path = tmp_path / "x.contacts.json"
    path.mkdir()  # reading a folder fails with an OSError other than "not found"
    _one_line_data_error(path, "cannot read the annotation")


def test_no_contact_sidecar_round_trips(tmp_path: Path):
    path = _sidecar(tmp_path, {"contact_kind": "none", "contact_surface": "none"},
                    np.zeros((0, 3)))
    assert json.loads(path.read_text())["points"] == []
    ann = read_annotation(path)
    assert ann.points is not None and ann.points.shape == (0, 3) and ann.contact_kind == "none"


@pytest.mark.parametrize(("field", "value"), [
    ("rig", "lab"), ("camera", "orbiting"), ("contact_kind", "edge"), ("contact_surface", "none"),
])
def test_episode_metadata_outside_the_contract_is_refused(field: str, value: str):
    good = EpisodeInfo("e", "block", "seen", "point", "table", "real", 3, "moving")
    assert EpisodeInfo.from_metadata(good.to_metadata()) == good
    with pytest.raises(ValueError, match=f"{field} '{value}'"):
        EpisodeInfo.from_metadata(good.to_metadata() | {field: value})


@pytest.mark.parametrize("overwrite", [False, True])
def test_a_file_in_place_of_the_folder_is_refused(tmp_path: Path, overwrite: bool):
    out = tmp_path / "rec"
    out.write_text("mine")
    with pytest.raises(ConfigError, match="exists and is not a folder"):
        record_dataset(load_rig_config("tiny"), out, seed=0, overwrite=overwrite)
    assert out.read_text() == "mine"


@pytest.mark.parametrize("text", ["[]", '"done"'])
def test_a_manifest_that_is_not_a_json_object_is_refused(tmp_path: Path, text: str):
    out = tmp_path / "rec"
    out.mkdir()
    (out / MANIFEST).write_text(text)
    with pytest.raises(ConfigError, match=f"{MANIFEST}: manifest is not a JSON object"):
        record_dataset(load_rig_config("tiny"), out, seed=0)
    assert [p.name for p in out.iterdir()] == [MANIFEST]


def test_only_the_recorders_own_temporary_files_are_removed(tmp_path: Path):
    cfg = load_rig_config("tiny", overrides={"dataset": {"seen_episodes": 1,
                                                         "unseen_episodes": 0}})
    out = tmp_path / "rec"
    out.mkdir()
    stranger, cache = out / ".tmp-othertool.part", out / ".tmp-cache"
    stranger.write_text("theirs")
    cache.mkdir()
    with pytest.raises(ConfigError, match="folder exists and is not a recording"):
        record_dataset(cfg, out, seed=0)  # checked before anything is removed
    assert stranger.read_text() == "theirs" and cache.is_dir()
    record_dataset(cfg, out, seed=0, overwrite=True)
    assert stranger.read_text() == "theirs" and cache.is_dir()
    manifest = json.loads((out / MANIFEST).read_text())
    (out / MANIFEST).write_text(json.dumps(manifest | {"status": "in_progress"}))
    partial = temp_sibling(out / "seen-00000.mcap")  # a run killed while writing it
    partial.write_bytes(b"half")
    record_dataset(cfg, out, seed=0)  # resumes, its own leftover gone
    assert not partial.exists() and stranger.read_text() == "theirs" and cache.is_dir()


def test_a_negative_rig_seed_is_refused(tmp_path: Path):
    with pytest.raises(ConfigError, match="seed must be >= 0, got -1"):
        record_dataset(load_rig_config("tiny"), tmp_path / "rec", seed=-1)
    assert not (tmp_path / "rec").exists()


def test_camera_elevation_must_stay_below_vertical():
    assert load_rig_config("tiny", overrides={"camera": {"elevation_deg": [30, 89.5]}})
    with pytest.raises(ConfigError, match="elevation_deg must stay below 90"):
        load_rig_config("tiny", overrides={"camera": {"elevation_deg": [30, 90]}})


@pytest.mark.parametrize(("text", "key"), [
    ("[timing]\nrate_hz = nan\n", "timing.rate_hz"),
    ("[physics]\nmax_rate_hz = inf\n", "physics.max_rate_hz"),
    ("[gel_images]\nrate_hz = nan\n", "gel_images.rate_hz"),
])
def test_a_value_that_is_not_a_finite_number_is_refused_naming_its_key(tmp_path: Path,
                                                                      text: str, key: str):
    path = tmp_path / "rig.toml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=rf"{path}: '{key}' must be a finite number, got "):
        load_rig_config("tiny", path)


def _failing(monkeypatch: pytest.MonkeyPatch, fails: int) -> list[dict]:
    """Make the next ``fails`` world draws fail; returns the generator state of every draw."""
    states: list[dict] = []

    def build(*args, **kwargs):
        states.append(args[-1].bit_generator.state)
        if len(states) <= fails:
            raise BuildError("no feasible grasp found for block")
        return REAL_BUILD(*args, **kwargs)

    monkeypatch.setattr(rig, "build_scenario", build)
    return states


def _messages(episode: rig.Episode) -> list[tuple]:
    return [(m.role, m.log_ns, repr(m.content)) for m in episode.messages]


def test_a_world_that_cannot_be_built_is_drawn_again_from_derived_seeds(monkeypatch):
    cfg = load_rig_config("tiny")
    spec = plan_episodes(cfg, seed=3)[0]
    first_try = simulate_episode(spec, cfg)
    states = _failing(monkeypatch, 2)
    retried = simulate_episode(spec, cfg)
    seeds = [spec.seed, *(np.random.SeedSequence([spec.seed, k]) for k in (1, 2))]
    assert states == [np.random.default_rng(s).bit_generator.state for s in seeds]
    assert retried.info.seed == spec.seed and _messages(retried) != _messages(first_try)
    _failing(monkeypatch, 2)
    assert _messages(simulate_episode(spec, cfg)) == _messages(retried)  # reproducible
    _failing(monkeypatch, 0)
    assert _messages(simulate_episode(spec, cfg)) == _messages(first_try)  # attempt 0 as before


def test_an_episode_no_draw_can_build_stops_recording_naming_it(monkeypatch, tmp_path: Path):
    cfg = load_rig_config("tiny")
    spec = plan_episodes(cfg, seed=TINY_SEED)[0]
    states = _failing(monkeypatch, BUILD_ATTEMPTS)
    out = tmp_path / "rec"
    with pytest.raises(DataError) as exc:
        record_dataset(cfg, out, seed=TINY_SEED, workers=1)
    message = str(exc.value)
    assert message.startswith(f"episode {spec.episode_id} (seed {spec.seed}): ")
    assert "\n" not in message and f"{BUILD_ATTEMPTS} attempts" in message
    assert len({repr(s) for s in states}) == BUILD_ATTEMPTS  # a new stream every attempt
    assert not list(out.glob("*.mcap"))
    assert json.loads((out / MANIFEST).read_text())["status"] == "in_progress"


@pytest.mark.parametrize(("changes", "problem"), [
    ({"episode_id": 5}, "episode_id must be a string, got an integer"),
    ({"object": True}, "object must be a string, got a boolean"),
    ({"object_set": ["seen"]}, "object_set must be a string, got a list"),
    ({"object": ""}, "object must not be empty"),
    ({"points": [[True, 0.0, 0.5]]}, "holds a boolean True, not a number"),
    ({"points": [["0.1", 0.0, 0.5]]}, "holds a string '0.1', not a number"),
    ({"points": "[[0.0, 0.0, 0.5]]"}, "points must be a list"),
    ({"points": [[1e39, 0.0, 0.5]]}, "not finite as float32"),
    ({"points": [[2000.0, 0.0, 0.5]]}, "beyond 1000 m"),
    ({"source": "model"}, "source 'model' is not one of"),
    ({"suggested": [True, False]}, "suggested has 2 entries for 1 points"),
    ({"suggested": ["yes"]}, "suggested must be a list of true/false"),
    ({"cloud_stamp_ns": 1.5e18}, "cloud_stamp_ns must be an integer number of ns"),
    ({"colour": "red"}, "unknown field 'colour'"),
    ({"mode": "per_frame"}, "field 'points' belongs to mode 'static'"),
    ({"mode": "per_frame", "points": None, "frames": []}, "belongs to mode 'static'"),
])
def test_sidecar_types_are_never_coerced(tmp_path: Path, changes: dict, problem: str):
    _one_line_data_error(_sidecar(tmp_path, changes), problem)


def _per_frame(folder: Path, frames: list) -> Path:
    path = _sidecar(folder, {"mode": "per_frame"})
    doc = json.loads(path.read_text())
    del doc["points"]
    path.write_text(json.dumps(doc | {"frames": frames}))
    return path


@pytest.mark.parametrize(("frames", "problem"), [
    ([{"stamp_ns": 1.5e18, "points": []}], "frames[0].stamp_ns must be an integer"),
    ([{"stamp_ns": 1_767_225_600_000_000_001.0, "points": []}], "must be an integer"),
    ([{"stamp_ns": "5", "points": []}], "got a string"),
    ([{"stamp_ns": 0, "points": []}], "not a positive int64 stamp (0 means unset)"),
    ([{"stamp_ns": 0, "points": []}, {"stamp_ns": 0, "points": []}], "stamp"),
    ([{"stamp_ns": -3, "points": []}], "not a positive int64 stamp"),
    ([{"stamp_ns": 2**63, "points": []}], "not a positive int64 stamp"),
    ([{"stamp_ns": 7, "points": []}, {"stamp_ns": 7, "points": []}],
     "frames[1].stamp_ns 7 repeats an earlier frame's stamp"),
    ([{"stamp_ns": 7}], "frames[0] must be an object with exactly stamp_ns and points"),
    ([], "frames must be a non-empty list"),
    ([{"stamp_ns": 7, "points": [0.0, 0.0, 0.5]}], "frames[0].points[0] must be an [x, y, z]"),
])
def test_per_frame_stamps_are_unique_positive_integers(tmp_path: Path, frames: list,
                                                       problem: str):
    _one_line_data_error(_per_frame(tmp_path, frames), problem)


@pytest.mark.parametrize(("text", "problem"), [
    ("[" * 100_000 + "]" * 100_000, "nested deeper than 8 levels"),
    ('{"a": ' * 50_000 + "1" + "}" * 50_000, "nested deeper than 8 levels"),
    (None, "out of range"),  # a 5,000-digit integer
    ("1e400", "not finite as float32"),
    ("NaN", "NaN is not a JSON number"),
    ("Infinity", "Infinity is not a JSON number"),
])
def test_hostile_json_is_one_error_not_a_crash(tmp_path: Path, text: str | None, problem: str):
    path = _sidecar(tmp_path, {})
    good = path.read_text()
    if text is None:
        path.write_text(good.replace("0.5", "9" * 5000))
    elif text.startswith(("[", "{")):
        path.write_text(text)
    else:
        path.write_text(good.replace("0.5", text))
    _one_line_data_error(path, problem)


def test_brackets_inside_strings_do_not_count_as_nesting(tmp_path: Path):
    path = _sidecar(tmp_path, {"object": "[[[[[[[[[[mug]]]]]]]]]] {{{{{{{{{{",
                               "annotator": 'a "b"'})
    assert read_annotation(path).object.startswith("[[[[")


def test_provenance_round_trips(tmp_path: Path):
    path = tmp_path / "x.contacts.json"
    ann = ContactAnnotation("x", "mug", "unseen", "line", "table",
                            points=np.array([[0.0, 0.0, 0.5], [0.01, 0.0, 0.5]]),
                            annotator="A. Person", suggested_by="runs/unic/seed0",
                            suggested=[True, False], cloud_stamp_ns=1_767_225_600_123_456_789)
    write_annotation(path, ann)
    back = read_annotation(path)
    assert (back.annotator, back.source, back.suggested_by, back.suggested,
            back.cloud_stamp_ns) == ("A. Person", "manual", "runs/unic/seed0", [True, False],
                                     1_767_225_600_123_456_789)


def test_a_rig_sidecar_written_before_source_existed_is_geometry(tmp_path):
    """Recordings of earlier releases keep ingesting: their rig sidecars had no ``source``;
    a person's sidecar without one stays ``manual`` (checked against the cloud)."""
    import json

    from record.annotation import SIM_ANNOTATOR, parse_annotation

    doc = {"format": "unic.contact-annotation/1", "episode_id": "e", "object": "mug",
           "object_set": "seen", "contact_kind": "point", "contact_surface": "table",
           "mode": "static", "points": [[0.0, 0.0, 0.5]]}
    def source(d: dict) -> str:
        return parse_annotation(json.dumps(d)).source

    assert source({**doc, "annotator": SIM_ANNOTATOR}) == "geometry"
    assert source({**doc, "annotator": "Ada"}) == source(doc) == "manual"
