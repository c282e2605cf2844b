"""Units of ingest: PointCloud2 and image decoding by declared layout, quaternions, the sync
rule, the crop and sampling, and the config."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from configs import preset_path
from ingest import load_ingest_config
from ingest.config import IngestConfig
from ingest.decoders import canonical_quaternion, cloud_columns, markers
from ingest.sync import effective_stamps, gaps, nearest, stamp_order
from store.config import to_dict
from store.errors import ConfigError
from store.preprocess import CropConfig, SamplingConfig, crop, frame_rng, sample

msg_ns = SimpleNamespace  # a stand-in for a decoded ROS message (attribute access)


def _cloud(xyz: np.ndarray, big: bool = False, step: int = 12, dtype: str = "f4",
           rows: int = 1, row_pad: int = 0, extra: bool = False) -> SimpleNamespace:
    """A PointCloud2-like message: x y z at 0/size/2*size, optional rgb after them."""
    size = np.dtype(dtype).itemsize
    order = ">" if big else "<"
    names, formats, offsets = list("xyz"), [order + dtype] * 3, [0, size, 2 * size]
    if extra:
        names, formats, offsets = [*names, "rgb"], [*formats, order + "u4"], [*offsets, 3 * size]
    rec = np.zeros(len(xyz), np.dtype({"names": names, "formats": formats, "offsets": offsets,
                                       "itemsize": step}))
    rec["x"], rec["y"], rec["z"] = xyz.T
    width = len(xyz) // rows
    body = rec.tobytes()
    row = width * step
    data = b"".join(body[r * row:(r + 1) * row] + b"\xee" * row_pad for r in range(rows))
    codes = {"f4": 7, "f8": 8}
    fields = [msg_ns(name=c, offset=o, datatype=codes[dtype], count=1) for c, o in
              zip("xyz", offsets, strict=False)]
    if extra:
        fields.append(msg_ns(name="rgb", offset=3 * size, datatype=6, count=1))
    return msg_ns(fields=fields, is_bigendian=big, width=width, height=rows, point_step=step,
              row_step=row + row_pad, data=data)


XYZ = np.random.default_rng(0).uniform(-1, 1, (12, 3)).astype(np.float32)


@pytest.mark.parametrize("kwargs", [
    {}, {"big": True}, {"step": 32, "extra": True}, {"dtype": "f8", "step": 32},
    {"rows": 3, "row_pad": 7}, {"rows": 4, "big": True, "step": 20, "extra": True},
])
def test_pointcloud2_is_read_by_its_declared_fields(kwargs: dict):
    np.testing.assert_array_equal(np.stack(cloud_columns(_cloud(XYZ, **kwargs)), 1), XYZ)


def test_invalid_points_are_removed_by_the_crop():
    xyz = XYZ.copy()
    xyz[1] = np.nan
    xyz[3, 2] = np.inf
    xyz[5] = 0.0
    everything = CropConfig(x=(-9.0, 9.0), y=(-9.0, 9.0), z=(-9.0, 9.0))
    np.testing.assert_array_equal(crop(cloud_columns(_cloud(xyz, big=True)), everything),
                                  XYZ[[0, 2, 4, *range(6, 12)]])


def test_pointcloud2_contradicting_itself_is_refused():
    msg = _cloud(XYZ)
    msg.data = msg.data[:-1]
    with pytest.raises(ValueError, match="shorter than declared"):
        cloud_columns(msg)
    msg = _cloud(XYZ)
    msg.fields = msg.fields[:2]
    with pytest.raises(ValueError, match="no field 'z'"):
        cloud_columns(msg)


def _image(grid: np.ndarray, big: bool = False, pad: int = 0,
           encoding: str = "32FC2") -> SimpleNamespace:
    h, w, _ = grid.shape
    rows = grid.astype(">f4" if big else "<f4").reshape(h, w * 2)
    data = b"".join(r.tobytes() + b"\0" * pad for r in rows)
    return msg_ns(encoding=encoding, height=h, width=w, step=w * 8 + pad, is_bigendian=int(big),
              data=data)


@pytest.mark.parametrize("kwargs", [{}, {"big": True}, {"pad": 8}])
def test_tactile_image_of_any_grid(kwargs: dict):
    grid = np.random.default_rng(1).normal(size=(5, 11, 2)).astype(np.float32)
    np.testing.assert_array_equal(markers(_image(grid, **kwargs)), grid)


def test_tactile_image_with_another_encoding_is_refused():
    with pytest.raises(ValueError, match="encoding '16UC1'"):
        markers(_image(np.zeros((7, 9, 2)), encoding="16UC1"))


def test_quaternion_is_normalised_with_w_non_negative():
    def orientation(x, y, z, w):
        return msg_ns(x=x, y=y, z=z, w=w)

    np.testing.assert_allclose(canonical_quaternion(orientation(0, 0, 2, -2)),
                               [0, 0, -np.sqrt(0.5), np.sqrt(0.5)], atol=1e-7)
    np.testing.assert_allclose(canonical_quaternion([0, 0, 2, -2]),
                               [0, 0, -np.sqrt(0.5), np.sqrt(0.5)], atol=1e-7)
    assert np.isnan(canonical_quaternion(orientation(0, 0, 0, 0))).all()


def test_nearest_within_tolerance_never_holds_a_sample():
    ref = np.array([0, 100, 200, 300, 400])
    stamps = np.array([-20, 130, 151, 390])
    idx, skew, ok = nearest(ref, stamps, tolerance_ns=50)
    assert ok.tolist() == [True, True, True, False, True]
    assert idx[ok].tolist() == [0, 1, 2, 3]
    assert skew[ok].tolist() == [-20, 30, -49, -10]
    _, skew, ok = nearest(np.array([100]), np.array([80, 120]), 50)
    assert skew.tolist() == [-20] and ok.all()  # a tie takes the earlier sample
    assert not nearest(ref, np.zeros(0, np.int64), 50)[2].any()


def test_stamp_order_repairs_and_counts():
    order, late = stamp_order(np.array([10, 30, 20, 40, 40, 50]))
    assert order.tolist() == [0, 2, 1, 3, 5] and late == 2
    assert effective_stamps(np.array([5, 0]), np.array([7, 9])).tolist() == [5, 9]
    assert gaps(np.array([0, 100, 300, 310, 700]), 100.0) == 1 + 3


def test_crop_keeps_the_box_inclusive():
    cfg = IngestConfig().crop
    pts = np.array([[0.22, 0.18, 0.85], [0.221, 0, 0.5], [0, -0.181, 0.5], [0, 0, 0.149],
                    [-0.22, -0.18, 0.15]], np.float32)
    np.testing.assert_array_equal(crop(tuple(pts.T), cfg), pts[[0, 4]])


def test_sampling_is_reproducible_and_exact():
    rng = np.random.default_rng(2)
    xyz = rng.uniform(0, 1, (4000, 3)).astype(np.float32)
    cfg = SamplingConfig()
    a, flag = sample(xyz, cfg, frame_rng(0, "ep", 123))
    b, _ = sample(xyz, cfg, frame_rng(0, "ep", 123))
    c, _ = sample(xyz, cfg, frame_rng(0, "ep", 124))
    assert a.shape == (1024, 3) and not flag and len(np.unique(a, axis=0)) == 1024
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    # farthest-point: spread much wider than a random subset's nearest neighbours
    d = np.linalg.norm(a[:, None] - a[None], axis=-1) + np.eye(1024) * 9
    r = xyz[:1024]
    dr = np.linalg.norm(r[:, None] - r[None], axis=-1) + np.eye(1024) * 9
    assert d.min(1).mean() > 1.4 * dr.min(1).mean()


def test_default_toml_equals_the_code_defaults():
    assert to_dict(load_ingest_config(preset_path("ingest", "default"))) == to_dict(
        IngestConfig())


@pytest.mark.parametrize(("text", "problem"), [
    ("[topics]\ncloud = '/x'\n", "topics: unknown role 'cloud'"),
    ("modalities = ['points', 'sonar']\n", "unknown modality 'sonar'"),
    ("modalities = ['rotation', 'points']\n", "'points' first"),
    ("required = ['points', 'sonar']\n", "unknown role 'sonar'"),
    ("required = ['wrench']\n", "'points' cannot be optional"),
    ("[sync]\ntolerance_ms = 500.0\n", "tolerance_ms"),
    ("[sync]\nrate_hz = 40.0\ntolerance_ms = 30.0\n", "tolerance_ms must lie in (0, one period]"),
    ("[sampling]\nseed = -1\n", "sampling.seed must be >= 0"),
    ("[sampling]\npoints = 200000\nheight = 17\n", "1 <= height <= 16"),
    ("[crop]\nz = [0.9, 0.1]\n", "crop.z"),
    ("[topics]\nwrench = '/camera/depth/points'\n", "same topic"),
    ("[sync.streams.wrench]\ntolerance_ms = nan\n",
     "'sync.streams.wrench.tolerance_ms' must be a finite number, got nan"),
    ("[depth]\nunit_16uc1 = inf\n", "'depth.unit_16uc1' must be a finite number, got inf"),
    ("[gel]\nmm_per_px = nan\n", "'gel.mm_per_px' must be a finite number, got nan"),
])
def test_bad_ingest_configs_name_the_problem(tmp_path: Path, text: str, problem: str):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=problem.replace("(", r"\(")):
        load_ingest_config(path)


def test_sync_tolerance_defaults_to_half_the_period(tmp_path: Path):
    assert IngestConfig().sync.tolerance == 50.0
    path = tmp_path / "lab.toml"
    path.write_text("[sync]\nrate_hz = 5.0\n")  # the default follows a later layer's rate
    cfg = load_ingest_config(path)
    assert cfg.sync.tolerance_ms is None and cfg.sync.tolerance_ns == 100_000_000
    assert cfg.content()["sync"] == {"rate_hz": 5.0, "tolerance_ms": 100.0}
    fast = load_ingest_config(path, {"sync": {"rate_hz": 30}})  # 33 ms period: 50 ms is too much
    assert fast.sync.tolerance == pytest.approx(500 / 30)
    assert load_ingest_config(path, {"sync": {"tolerance_ms": 30}}).sync.tolerance == 30.0
    # a store ingested with the old explicit 50 ms at 10 Hz has the same content as the default
    assert load_ingest_config(overrides={"sync": {"tolerance_ms": 50}}).content() == (
        IngestConfig().content())


def test_overrides_apply_after_the_file(tmp_path: Path):
    path = tmp_path / "lab.toml"
    path.write_text("[topics]\nwrench = '/netft/data'\n")
    cfg = load_ingest_config(path, {"sync": {"tolerance_ms": 20}})
    assert cfg.topics["wrench"] == "/netft/data" and cfg.sync.tolerance_ms == 20.0
    assert cfg.topics["points"] == "/camera/depth/points"
