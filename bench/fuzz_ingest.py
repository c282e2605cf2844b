"""Fuzzing ``ingest``: mutants of real recordings and sidecars, each beside a good recording,
ingested over an existing store, judged by an oracle that knows nothing of ingest's checks.

    python -m bench.fuzz_ingest --mutants 320 --markdown fuzz.md

Sources (made once, by the project's own rig and by ``rosbags``): a rig MCAP recording (zstd
chunks with CRCs), the same messages unchunked without CRCs, the same with a data-section CRC,
and a rosbag2 folder (MCAP storage) of the same messages, each with its sidecar. Mutants (a
seeded catalogue, :func:`catalogue`): truncations, bit and byte flips, zeroed blocks, lying
PointCloud2 layouts, NaN/Inf samples, odd stamps and log times, odd ``unic.episode``
metadata, foreign schemas, damaged or odd sidecars, and damaged rosbag2 folders.

Each mutant is ingested in a fresh copy of a store holding one other episode, beside a good
recording, in a child process with a time limit. Outcomes:

- ``rejected``: the mutant failed with one line naming it, its episode is not stored;
- ``unchanged``: stored, and its frames equal those of the unmutated file's ingest;
- ``repaired``: stored, differing, and the oracle finds nothing wrong;
- ``garbage``: stored, and the oracle finds a value that is not in the unmutated file
  (points, wrench, pose, tactile compared with an independent decode of it by ``mcap`` +
  ``mcap_ros2``), a non-finite value, an impossible stamp, or annotation points that differ
  from the unmutated sidecar (``garbage (sidecar)``);
- ``traceback``: an exception escaped ingest, a failure was an unexpected one (a bug), or a
  message spanned lines; ``hang``: the time limit passed; ``lost good``: the good recording
  (or the store's other episode) is not stored as it should be.

Tracebacks, hangs and lost good files must be zero. Not a test (the fast subset in
``tests/test_fuzz_ingest.py`` asserts those zeros); prints the table under a line naming the
run (mutants, seed, time limit, machine), ``--markdown`` writes the same to a file of its own
(replaced, atomically, every 20 mutants and at the end; docs/fuzz_ingest.md quotes a run).
"""

from __future__ import annotations

import argparse
import collections
import json
import multiprocessing
import shutil
import struct
import tempfile
import time
from collections.abc import Callable, Collection, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from bench.common import machine, run_main
from store.atomic import write_text_atomic
from store.modalities import role

OUTCOMES = ("rejected", "unchanged", "repaired", "garbage", "garbage (sidecar)", "traceback",
            "hang", "lost good")
_ROLES = ("points", "ee_pose", "wrench", "tactile_left", "tactile_right")
"""The mutated streams (``store.modalities`` roles: the contract's topics and types)."""
CLOUDS, POSE, WRENCH = (role(name).topic for name in _ROLES[:3])
TACTILE = tuple(role(name).topic for name in _ROLES[3:])
GOOD, OTHER, VICTIM = "seen-00001", "seen-00002", "seen-00003"
"""Episodes of the rig recording: the good one beside each mutant, the one already stored,
and the one mutated."""


@dataclass(frozen=True)
class Mutant:
    """One mutation: ``family`` names the builder, ``source`` the unmutated file kind
    (``chunked``, ``plain`` (no CRC), ``datacrc``, ``rosbag2``), ``params`` its settings."""

    name: str
    family: str
    source: str = "chunked"
    params: dict[str, Any] = field(default_factory=dict)


# -- sources ---------------------------------------------------------------------------------


def make_sources(work: Path, rig: Path | None = None) -> dict[str, Path]:
    """Record the rig's tiny preset (seed 7) unless ``rig`` is such a recording already (only
    read), and derive every source kind from its VICTIM episode; returns paths: ``rig`` (the
    recording folder), ``store`` (OTHER ingested), and one recording path per source kind
    (sidecar beside it)."""
    from ingest import ingest, load_ingest_config
    from record.sim import load_rig_config
    from record.sim.dataset import record_dataset

    if rig is None:
        rig = work / "rig"
        record_dataset(load_rig_config("tiny"), rig, seed=7, preset="tiny")
    out: dict[str, Path] = {"rig": rig, "store": work / "store"}
    report = ingest(sorted(rig.glob(f"{OTHER}.*")), out["store"], load_ingest_config(),
                    workers=1)
    assert report.ok, report.failed
    victim = rig / f"{VICTIM}.mcap"
    for kind, options in (("chunked", None), ("plain", {"use_chunking": False}),
                          ("datacrc", {"use_chunking": False, "enable_data_crcs": True})):
        folder = work / "sources" / kind
        folder.mkdir(parents=True)
        out[kind] = folder / victim.name
        if options is None:
            shutil.copy(victim, out[kind])
        else:
            rewrite(victim, out[kind], writer=options)
        shutil.copy(sidecar(victim), sidecar(out[kind]))
    folder = work / "sources" / "rosbag2"
    folder.mkdir(parents=True)
    out["rosbag2"] = folder / VICTIM
    to_rosbag2(victim, out["rosbag2"])
    shutil.copy(sidecar(victim), sidecar(out["rosbag2"]))
    return out


def sidecar(recording: Path) -> Path:
    """The annotation sidecar beside ``recording`` (``record.annotation.sidecar_path``: an
    MCAP file's or a rosbag2 folder's)."""
    from record.annotation import sidecar_path

    return sidecar_path(recording)


Payload = Callable[[str, int, int, bytes], list[tuple[int, bytes]]]
"""``payload(topic, k, log_ns, data)`` -> the (log time, data) messages written instead."""


def rewrite(src: Path, dst: Path, payload: Payload | None = None,
            schema_text: dict[str, bytes] | None = None, metadata: dict[str, str] | None = None,
            drop_metadata: bool = False, encoding: str = "cdr", profile: str = "ros2",
            writer: dict[str, Any] | None = None, drop: Collection[str] = (),
            retype: Callable[[str, str], str] | None = None,
            pace: Callable[[str], None] | None = None) -> None:
    """Copy the MCAP ``src`` to ``dst`` message by message, changing what is asked: messages
    (``payload``), schema texts per topic, episode metadata entries (or none), the message
    encoding, the profile, the writer's options (``use_chunking``, ``enable_crcs``, ...), topics
    left out (``drop``), schema names (``retype(topic, name)``). ``pace(topic)`` is called after
    each message, written and flushed: a recorder's pace, for a reader following the file."""
    from mcap.reader import make_reader
    from mcap.writer import Writer

    with src.open("rb") as fh, dst.open("wb") as out:
        reader = make_reader(fh)
        w = Writer(out, **(writer or {}))
        w.start(profile=profile)
        if not drop_metadata:
            for m in reader.iter_metadata():
                w.add_metadata(m.name, {**m.metadata, **(metadata or {})})
        channels: dict[int, int] = {}
        counts: collections.Counter[str] = collections.Counter()
        for schema, ch, msg in reader.iter_messages():
            if ch.topic in drop:
                continue
            if ch.id not in channels:
                name = retype(ch.topic, schema.name) if retype else schema.name
                text = (schema_text or {}).get(ch.topic, schema.data)
                sid = w.register_schema(name, schema.encoding, text)
                channels[ch.id] = w.register_channel(ch.topic, encoding, sid)
            k = counts[ch.topic]
            counts[ch.topic] += 1
            out_msgs = payload(ch.topic, k, msg.log_time, msg.data) if payload else [
                (msg.log_time, msg.data)]
            for log_ns, data in out_msgs:
                w.add_message(channels[ch.id], log_ns, data, msg.publish_time)
            if pace is not None:
                out.flush()
                pace(ch.topic)
        w.finish()


def to_rosbag2(src: Path, folder: Path) -> None:
    """The messages of the rig MCAP ``src`` as a rosbag2 folder (MCAP storage, rosbags)."""
    from mcap.reader import make_reader
    from rosbags.rosbag2 import StoragePlugin
    from rosbags.rosbag2 import Writer as Bag2Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    with src.open("rb") as fh, Bag2Writer(folder, version=9,
                                         storage_plugin=StoragePlugin.MCAP) as bag:
        conns: dict[str, Any] = {}
        for schema, ch, msg in make_reader(fh).iter_messages(log_time_order=True):
            if ch.topic not in conns:
                conns[ch.topic] = bag.add_connection(ch.topic, schema.name, typestore=ts)
            bag.write(conns[ch.topic], msg.log_time, msg.data)


# -- the catalogue ---------------------------------------------------------------------------

_LAYOUTS = ["point_step_small", "point_step_huge", "row_step_small", "width_lies",
            "height_zero", "x_offset_out", "float64_declared", "unknown_datatype",
            "count_zero", "bigendian", "no_z", "duplicate_x", "empty_data", "odd_data_length"]
_NONFINITE = ["cloud_all_nan", "cloud_some_inf", "wrench_nan", "wrench_inf_all", "pose_zero_q",
              "pose_nan", "tactile_inf", "tactile_nan_all"]
_STAMPS = ["negative_sec", "sec_max", "nanosec_huge", "all_zero", "clouds_same_stamp",
           "reversed", "log_time_max", "log_time_zero", "far_future", "one_duplicate",
           "shuffled", "clock_jump_back"]
_METADATA = [("seed", str(10**40)), ("seed", "-1"), ("seed", "abc"), ("seed", "1e400"),
             ("episode_id", ""), ("episode_id", "a/b"), ("episode_id", ".."),
             ("episode_id", "x" * 100_000), ("object_set", "maybe"), ("contact_kind", "x"),
             ("camera", "sideways"), ("rig", ""), ("object", "\u0000\u0001")]
_SCHEMAS = [("empty", CLOUDS), ("empty", WRENCH), ("foreign", POSE), ("garbage", CLOUDS),
            ("encoding_json", ""), ("profile_ros1", "")]
_SIDECAR = ["truncate", "flip", "nan", "infinity", "overflow64", "overflow32", "deep",
            "huge_int", "string_number", "bool_number", "list_string", "missing_points",
            "wrong_episode", "empty", "not_json", "extra_key", "points_shape", "null_points",
            "negative_zero", "per_frame_duplicate"]
_ROSBAG = ["truncate_storage", "flip_storage", "no_metadata", "flip_metadata",
           "truncate_metadata", "no_storage", "count_lies", "type_renamed"]


def catalogue(count: int, seed: int = 0) -> list[Mutant]:
    """``count`` mutants (at least one of every named kind; the rest random bytes-level ones),
    reproducible from ``seed``."""
    rng = np.random.default_rng(seed)
    out: list[Mutant] = []
    out += [Mutant(f"layout-{n}", "layout", params={"kind": n}) for n in _LAYOUTS]
    out += [Mutant(f"nonfinite-{n}", "nonfinite", params={"kind": n}) for n in _NONFINITE]
    out += [Mutant(f"stamps-{n}", "stamps", params={"kind": n}) for n in _STAMPS]
    out += [Mutant(f"metadata-{k}-{i}", "metadata", params={"key": k, "value": v})
            for i, (k, v) in enumerate(_METADATA)]
    out += [Mutant(f"schema-{n}-{i}", "schema", params={"kind": n, "topic": t})
            for i, (n, t) in enumerate(_SCHEMAS)]
    out += [Mutant(f"sidecar-{n}", "sidecar", params={"kind": n, "seed": i})
            for i, n in enumerate(_SIDECAR)]
    out += [Mutant(f"rosbag2-{n}", "rosbag2", "rosbag2", {"kind": n, "seed": i})
            for i, n in enumerate(_ROSBAG)]
    kinds = [("truncate", "chunked"), ("flip", "chunked"), ("byte", "chunked"),
             ("zero", "chunked"), ("flip", "plain"), ("flip", "datacrc"),
             ("truncate", "plain"), ("flip", "rosbag2"), ("sidecar_flip", "chunked"),
             ("sidecar_truncate", "chunked")]
    i = 0
    while len(out) < count:
        kind, source = kinds[i % len(kinds)]
        family = "sidecar" if kind.startswith("sidecar") else (
            "rosbag2" if source == "rosbag2" else "bytes")
        params = {"kind": kind.removeprefix("sidecar_"), "seed": int(rng.integers(2**31))}
        if source == "rosbag2":
            params["kind"] = "flip_storage"
        out.append(Mutant(f"{family}-{kind}-{source}-{i}", family, source, params))
        i += 1
    return out


# -- builders --------------------------------------------------------------------------------


def build(m: Mutant, sources: dict[str, Path], folder: Path) -> Path:
    """Write mutant ``m`` (recording and sidecar) into ``folder``; returns the recording."""
    src = sources[m.source]
    dst = folder / src.name
    if m.family != "rosbag2":
        shutil.copy(sidecar(src), sidecar(dst))
    builder = {"bytes": _bytes, "layout": _message, "nonfinite": _message,
               "stamps": _stamps, "metadata": _metadata, "schema": _schema,
               "sidecar": _sidecar, "rosbag2": _rosbag2}[m.family]
    builder(m, src, dst)
    return dst


def _damage(data: bytes, kind: str, rng: np.random.Generator) -> bytes:
    """``data`` truncated, with a flipped bit, a random byte or a zeroed 64-byte block."""
    b = bytearray(data)
    at = int(rng.integers(0, len(b)))
    if kind == "truncate":
        return bytes(b[:at])
    if kind == "flip":
        b[at] ^= 1 << int(rng.integers(8))
    elif kind == "byte":
        b[at] = int(rng.integers(256))
    elif kind == "zero":
        b[at:at + 64] = bytes(len(b[at:at + 64]))
    return bytes(b)


def _bytes(m: Mutant, src: Path, dst: Path) -> None:
    rng = np.random.default_rng(m.params["seed"])
    dst.write_bytes(_damage(src.read_bytes(), m.params["kind"], rng))


def _typestore() -> Any:
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_HUMBLE)


_TYPES = {role(name).topic: role(name).msgtype for name in _ROLES}
"""Topic -> the ROS 2 type the recording contract writes on it."""


def _edit(topic: str, fn: Callable[[Any, int], Any]) -> Payload:
    """A payload change decoding each message of ``topic`` with rosbags, passing it through
    ``fn(message, k)`` and encoding it again."""
    ts = _typestore()

    def change(t: str, k: int, log_ns: int, data: bytes) -> list[tuple[int, bytes]]:
        if t != topic:
            return [(log_ns, data)]
        msg = fn(ts.deserialize_cdr(data, _TYPES[t]), k)
        return [(log_ns, bytes(ts.serialize_cdr(msg, _TYPES[t])))]

    return change


def _layout(kind: str) -> Callable[[Any, int], Any]:
    import dataclasses as dc

    def fields(msg: Any, **changes: Any) -> list[Any]:
        out = list(msg.fields)
        for name, change in changes.items():
            out = [dc.replace(f, **change) if f.name == name else f for f in out]
        return out

    def lie(msg: Any, k: int) -> Any:
        if k % 2:  # every other cloud lies
            return msg
        data = msg.data
        table: dict[str, dict[str, Any]] = {
            "point_step_small": {"point_step": 4},
            "point_step_huge": {"point_step": 10**6},
            "row_step_small": {"row_step": 3},
            "width_lies": {"width": msg.width * 10},
            "height_zero": {"height": 0},
            "x_offset_out": {"fields": fields(msg, x={"offset": 10**5})},
            "float64_declared": {"fields": fields(msg, x={"datatype": 8})},
            "unknown_datatype": {"fields": fields(msg, y={"datatype": 42})},
            "count_zero": {"fields": fields(msg, z={"count": 0})},
            "bigendian": {"is_bigendian": True},
            "no_z": {"fields": [f for f in msg.fields if f.name != "z"]},
            "duplicate_x": {"fields": fields(msg, y={"name": "x"})},
            "empty_data": {"data": data[:0]},
            "odd_data_length": {"data": data[:-5]},
        }
        return dc.replace(msg, **table[kind])

    return lie


def _nonfinite(kind: str) -> tuple[str, Callable[[Any, int], Any]]:
    import dataclasses as dc

    def cloud(value: float, share: float) -> Callable[[Any, int], Any]:
        def change(msg: Any, k: int) -> Any:
            if k != 2:
                return msg
            xyz = np.frombuffer(msg.data.tobytes(), "<f4").copy().reshape(-1, msg.point_step
                                                                            // 4)
            xyz[: int(len(xyz) * share), :3] = value
            return dc.replace(msg, data=np.frombuffer(xyz.tobytes(), np.uint8))
        return change

    def wrench(value: float, every: bool) -> Callable[[Any, int], Any]:
        def change(msg: Any, k: int) -> Any:
            if not every and k != 1:
                return msg
            force = dc.replace(msg.wrench.force, x=value)
            return dc.replace(msg, wrench=dc.replace(msg.wrench, force=force))
        return change

    def pose(q: tuple[float, ...]) -> Callable[[Any, int], Any]:
        def change(msg: Any, k: int) -> Any:
            if k != 1:
                return msg
            o = dc.replace(msg.pose.orientation, x=q[0], y=q[1], z=q[2], w=q[3])
            return dc.replace(msg, pose=dc.replace(msg.pose, orientation=o))
        return change

    def image(value: float, every: bool) -> Callable[[Any, int], Any]:
        def change(msg: Any, k: int) -> Any:
            if not every and k != 1:
                return msg
            px = np.frombuffer(msg.data.tobytes(), "<f4").copy()
            px[:: 1 if every else 7] = value
            return dc.replace(msg, data=np.frombuffer(px.tobytes(), np.uint8))
        return change

    nan, inf = float("nan"), float("inf")
    return {"cloud_all_nan": (CLOUDS, cloud(nan, 1.0)),
            "cloud_some_inf": (CLOUDS, cloud(inf, 0.3)),
            "wrench_nan": (WRENCH, wrench(nan, False)),
            "wrench_inf_all": (WRENCH, wrench(inf, True)),
            "pose_zero_q": (POSE, pose((0.0, 0.0, 0.0, 0.0))),
            "pose_nan": (POSE, pose((nan, 0.0, 0.0, 1.0))),
            "tactile_inf": (TACTILE[0], image(inf, False)),
            "tactile_nan_all": (TACTILE[1], image(nan, True))}[kind]


def _message(m: Mutant, src: Path, dst: Path) -> None:
    if m.family == "layout":
        rewrite(src, dst, _edit(CLOUDS, _layout(m.params["kind"])))
    else:
        topic, fn = _nonfinite(m.params["kind"])
        rewrite(src, dst, _edit(topic, fn))


def _set_stamp(data: bytes, sec: int, nanosec: int | None = None) -> bytes:
    """CDR bytes with the header stamp (after the 4-byte encapsulation) replaced."""
    nsec = struct.unpack_from("<I", data, 8)[0] if nanosec is None else nanosec
    return data[:4] + struct.pack("<iI", sec, nsec) + data[12:]


def _stamps(m: Mutant, src: Path, dst: Path) -> None:
    kind = m.params["kind"]
    sec0 = {}

    def change(t: str, k: int, log_ns: int, data: bytes) -> list[tuple[int, bytes]]:
        sec = struct.unpack_from("<i", data, 4)[0]
        sec0.setdefault(t, sec)
        clouds = t == CLOUDS
        if kind == "negative_sec" and clouds and k == 2:
            return [(log_ns, _set_stamp(data, -5))]
        if kind == "sec_max" and clouds and k == 3:
            return [(log_ns, _set_stamp(data, 2**31 - 1))]
        if kind == "nanosec_huge" and k == 1:
            return [(log_ns, _set_stamp(data, sec, 4_000_000_000))]
        if kind == "all_zero":
            return [(log_ns, _set_stamp(data, 0, 0))]
        if kind == "clouds_same_stamp" and clouds:
            return [(log_ns, _set_stamp(data, sec0[t], 0))]
        if kind == "reversed" and clouds:
            return [(log_ns, _set_stamp(data, sec0[t] + 100 - k))]
        if kind == "log_time_max" and k == 2:
            return [(2**64 - 1, data)]
        if kind == "log_time_zero":
            return [(0, data)]
        if kind == "far_future" and clouds and k == 4:
            return [(log_ns, _set_stamp(data, 2_000_000_000))]
        if kind == "one_duplicate" and k == 1:
            return [(log_ns, data), (log_ns, data)]
        if kind == "shuffled" and k % 3 == 1:
            return [(log_ns, _set_stamp(data, sec - 1))]
        if kind == "clock_jump_back" and clouds and k >= 3:
            return [(log_ns, _set_stamp(data, sec - 86_400))]
        return [(log_ns, data)]

    rewrite(src, dst, change)


def _metadata(m: Mutant, src: Path, dst: Path) -> None:
    rewrite(src, dst, metadata={m.params["key"]: m.params["value"]})


def _schema(m: Mutant, src: Path, dst: Path) -> None:
    kind, topic = m.params["kind"], m.params["topic"]
    if kind == "encoding_json":
        rewrite(src, dst, encoding="json")
    elif kind == "profile_ros1":
        rewrite(src, dst, profile="ros1")
    else:
        text = {"empty": b"", "foreign": b"int32 x\n", "garbage": b"\xff\xfe not a msg{{"}[kind]
        rewrite(src, dst, schema_text={topic: text})


def _sidecar_text(kind: str, doc: dict[str, Any], rng: np.random.Generator) -> str:
    text = json.dumps(doc)
    if kind in ("truncate", "flip"):
        return _damage(text.encode(), kind, rng).decode("utf-8", "replace")
    point = doc.get("points", [[0.0, 0.0, 0.5]])
    edits: dict[str, Any] = {
        "nan": lambda d: d | {"points": [[float("nan"), 0.0, 0.5]]},
        "huge_int": lambda d: d | {"points": [[10**400, 0, 0]]},
        "string_number": lambda d: d | {"points": [["0.1", "0", "0.5"]]},
        "bool_number": lambda d: d | {"points": [[True, False, True]]},
        "list_string": lambda d: d | {"object": ["a", "b"]},
        "missing_points": lambda d: {k: v for k, v in d.items() if k != "points"},
        "wrong_episode": lambda d: d | {"episode_id": "nobody"},
        "extra_key": lambda d: d | {"surprise": 1},
        "points_shape": lambda d: d | {"points": [[0.0, 0.5]]},
        "null_points": lambda d: d | {"points": None},
        "negative_zero": lambda d: d | {"points": [[-0.0, -0.0, 0.5]]},
        "per_frame_duplicate": lambda d: d | {"mode": "per_frame", "frames": [
            {"stamp_ns": 1, "points": point}, {"stamp_ns": 1, "points": []}]},
    }
    if kind in edits:
        return json.dumps(edits[kind](dict(doc)))
    raw = {"infinity": text.replace("0.5", "Infinity", 1),
           "overflow64": text.replace("0.5", "1e400", 1),
           "overflow32": text.replace("0.5", "1e39", 1),
           "deep": text[:-1] + ', "deep": ' + "[" * 50_000 + "]" * 50_000 + "}",
           "empty": "", "not_json": "\x00\x01 not json"}
    return raw[kind]


def _sidecar(m: Mutant, src: Path, dst: Path) -> None:
    shutil.copy(src, dst)
    rng = np.random.default_rng(m.params.get("seed", 0))
    doc = json.loads(sidecar(src).read_text())
    sidecar(dst).write_text(_sidecar_text(m.params["kind"], doc, rng))


def _rosbag2(m: Mutant, src: Path, dst: Path) -> None:
    shutil.copytree(src, dst)
    shutil.copy(sidecar(src), sidecar(dst))
    rng = np.random.default_rng(m.params["seed"])
    kind = m.params["kind"]
    storage = next(p for p in dst.iterdir() if p.suffix == ".mcap")
    meta = dst / "metadata.yaml"
    if kind in ("truncate_storage", "flip_storage"):
        storage.write_bytes(_damage(storage.read_bytes(), kind.split("_")[0], rng))
    elif kind in ("flip_metadata", "truncate_metadata"):
        meta.write_bytes(_damage(meta.read_bytes(), kind.split("_")[0], rng))
    elif kind == "no_metadata":
        meta.unlink()
    elif kind == "no_storage":
        storage.unlink()
    elif kind == "count_lies":
        meta.write_text(meta.read_text().replace("message_count: ", "message_count: 9"))
    elif kind == "type_renamed":
        meta.write_text(meta.read_text().replace("geometry_msgs/msg/WrenchStamped",
                                                 "geometry_msgs/msg/Wrench"))


# -- the oracle ------------------------------------------------------------------------------


@dataclass
class Truth:
    """An independent decode of the unmutated VICTIM file (``mcap`` + ``mcap_ros2``): every
    cloud point, pose quaternion, wrench and tactile sample as byte strings, the stamp range,
    the sidecar's points, and the frames the unmutated file's ingest stored."""

    points: set[bytes]
    quaternions: list[np.ndarray]
    wrenches: set[bytes]
    tactile: set[bytes]
    stamps: tuple[int, int]
    annotation: np.ndarray
    reference: dict[str, np.ndarray]


def truth(sources: dict[str, Path], work: Path) -> Truth:
    """The :class:`Truth` of the VICTIM recording."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    from ingest import ingest, load_ingest_config
    from store import open_store

    points: set[bytes] = set()
    quats, wrenches, tactile, stamps = [], set(), set(), []
    with sources["chunked"].open("rb") as fh:
        for _, ch, _, msg in make_reader(fh, decoder_factories=[DecoderFactory()]
                                         ).iter_decoded_messages():
            stamps.append(msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec)
            if ch.topic == CLOUDS:
                xyz = np.frombuffer(bytes(msg.data), "<f4").reshape(-1, msg.point_step // 4)
                points |= {r.tobytes() for r in np.ascontiguousarray(xyz[:, :3])}
            elif ch.topic == POSE:
                o = msg.pose.orientation
                quats.append(np.array([o.x, o.y, o.z, o.w], np.float64))
            elif ch.topic == WRENCH:
                f, t = msg.wrench.force, msg.wrench.torque
                wrenches.add(np.array([f.x, f.y, f.z, t.x, t.y, t.z], np.float32).tobytes())
            elif ch.topic in TACTILE:
                tactile.add(np.frombuffer(bytes(msg.data), "<f4").astype(np.float32).tobytes())
    doc = json.loads(sidecar(sources["chunked"]).read_text())
    ref_store = work / "reference"
    report = ingest([sources["chunked"]], ref_store, load_ingest_config(), workers=1)
    assert report.ok, report.failed
    return Truth(points, quats, wrenches, tactile, (min(stamps), max(stamps)),
                 np.asarray(doc.get("points") or np.zeros((0, 3)), np.float32).reshape(-1, 3),
                 _arrays(open_store(ref_store), VICTIM))


def _arrays(store: Any, episode: str) -> dict[str, np.ndarray]:
    f = store.frames(episodes=[episode])
    out = {"time_ns": f.time_ns, "contact_offsets": f.contact_offsets,
           "contact_values": f.contact_values}
    for name, v in f.values.items():
        out[f"values.{name}"] = v
        out[f"present.{name}"] = f.present[name]
    return out


def _same(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> bool:
    return a.keys() == b.keys() and all(
        a[k].shape == b[k].shape and np.array_equal(a[k], b[k], equal_nan=True) for k in a)


def judge(arrays: dict[str, np.ndarray], t: Truth) -> str | None:
    """What is wrong with a stored mutant episode (None: nothing), by the oracle alone."""
    stamps = arrays["time_ns"]
    lo, hi = t.stamps
    if len(stamps) and (np.any(np.diff(stamps) <= 0) or stamps.min() < lo - 10**9
                        or stamps.max() > hi + 10**9):
        return "impossible stamps"
    for key, v in arrays.items():
        if key.startswith("values.") and not np.isfinite(v).all():
            return f"non-finite {key}"
    pts = arrays["values.points"].reshape(-1, 3)
    if any(r.tobytes() not in t.points for r in np.ascontiguousarray(pts)):
        return "points not in the unmutated file"
    ok = arrays["present.wrench"]
    if any(w.astype(np.float32).tobytes() not in t.wrenches for w in arrays["values.wrench"][ok]):
        return "wrench not in the unmutated file"
    for q in arrays["values.rotation"][arrays["present.rotation"]]:
        if not any(min(np.abs(q - r).max(), np.abs(q + r).max()) < 1e-6 for r in t.quaternions):
            return "pose not in the unmutated file"
    for sample in arrays["values.tactile"][arrays["present.tactile"]]:
        if any(s.astype(np.float32).tobytes() not in t.tactile for s in sample):
            return "tactile not in the unmutated file"
    for i in range(len(stamps)):
        a, b = arrays["contact_offsets"][i:i + 2]
        got = arrays["contact_values"][a:b]
        if got.shape != t.annotation.shape or not np.array_equal(got, t.annotation):
            return "sidecar: annotation points differ from the unmutated sidecar"
    return None


# -- running ---------------------------------------------------------------------------------


def run_one(m: Mutant, sources: dict[str, Path], t: Truth, work: Path) -> tuple[str, str]:
    """Build mutant ``m``, ingest it beside the good recording over a copy of the store,
    and judge it: (outcome, detail)."""
    from ingest import ingest, load_ingest_config
    from store import open_store

    folder = work / m.name
    data = folder / "data"
    data.mkdir(parents=True)
    for part in (sources["rig"] / f"{GOOD}.mcap", sidecar(sources["rig"] / f"{GOOD}.mcap")):
        shutil.copy(part, data / part.name)
    store = folder / "store"
    shutil.copytree(sources["store"], store, symlinks=True)
    try:
        path = build(m, sources, data)
        report = ingest([data], store, load_ingest_config(), workers=1)
    except Exception as exc:  # what the harness counts
        return "traceback", f"{type(exc).__name__}: {exc}"[:160]
    bugs = [f.message for f in report.failed if f.unexpected or "\n" in f.message]
    if bugs:
        return "traceback", bugs[0][:160]
    stored = open_store(store)
    ids = set(stored.episodes["episode_id"])
    if GOOD not in ids or OTHER not in ids:
        return "lost good", f"stored: {sorted(ids)}; failed: {[f.path for f in report.failed]}"
    mine = [f for f in report.failed if f.path.startswith(str(path))]
    victim = next((e for e in ids if e not in (GOOD, OTHER)), None)
    if victim is None:
        return "rejected", (mine[0].message if mine else "not stored").removeprefix(
            str(folder))[:160]
    arrays = _arrays(stored, victim)
    shutil.rmtree(folder, ignore_errors=True)
    if _same(arrays, t.reference):
        return "unchanged", ""
    wrong = judge(arrays, t)
    if wrong is None:
        return "repaired", ""
    return ("garbage (sidecar)" if wrong.startswith("sidecar") else "garbage"), wrong


def _child(conn: Any, sources: dict[str, Path], t: Truth, work: Path) -> None:
    while True:
        m = conn.recv()
        if m is None:
            return
        conn.send(run_one(m, sources, t, work))


class _Runner:
    """A child process running mutants one by one; one that passes the time limit is killed
    (a hang) and a new child started."""

    def __init__(self, sources: dict[str, Path], t: Truth, work: Path):
        self.args = (sources, t, work)
        self.ctx = multiprocessing.get_context("spawn")
        self._start()

    def _start(self) -> None:
        self.conn, child = self.ctx.Pipe()
        self.proc = self.ctx.Process(target=_child, args=(child, *self.args), daemon=True)
        self.proc.start()

    def run(self, m: Mutant, limit_s: float) -> tuple[str, str]:
        self.conn.send(m)
        if self.conn.poll(limit_s):
            try:
                return self.conn.recv()
            except EOFError:
                pass
        else:
            self.proc.kill()
            self.proc.join()
            self._start()
            return "hang", f"still running after {limit_s:.0f} s"
        self.proc.join()
        self._start()
        return "traceback", f"the child died (exit code {self.proc.exitcode})"

    def close(self) -> None:
        self.conn.send(None)
        self.proc.join(5)


def fuzz(count: int, seed: int = 0, limit_s: float = 60.0, work: Path | None = None,
         only: set[str] | None = None, rig: Path | None = None
         ) -> Iterator[tuple[Mutant, str, str]]:
    """Run ``count`` mutants of the catalogue (those named in ``only``, if given) in
    ``work`` (default: a temporary folder), from ``rig`` (see :func:`make_sources`); yields
    (mutant, outcome, detail) as they finish."""
    with tempfile.TemporaryDirectory(prefix="unic-fuzz-") as tmp:
        base = work or Path(tmp)
        sources = make_sources(base, rig)
        t = truth(sources, base)
        runs = base / "runs"
        runs.mkdir()
        runner = _Runner(sources, t, runs)
        try:
            for m in catalogue(count, seed):
                if only is not None and m.name not in only:
                    continue
                outcome, detail = runner.run(m, limit_s)
                yield m, outcome, detail
        finally:
            runner.close()


def table(results: list[tuple[Mutant, str, str]]) -> str:
    """The Markdown table: outcomes per family, then the garbage found, one line each."""
    families = sorted({m.family for m, _, _ in results})
    counts = collections.Counter((m.family, o) for m, o, _ in results)
    head = "| family | mutants | " + " | ".join(OUTCOMES) + " |"
    lines = [head, "|" + "---|" * (len(OUTCOMES) + 2)]
    for fam in [*families, "all"]:
        row = [sum(1 for m, _, _ in results if fam in ("all", m.family))]
        row += [sum(c for (f, o), c in counts.items() if o == out and fam in ("all", f))
                for out in OUTCOMES]
        lines.append(f"| {fam} | " + " | ".join(map(str, row)) + " |")
    notes = [f"- `{m.name}`: {o}: {d}" for m, o, d in results
             if o not in ("rejected", "unchanged", "repaired")]
    return "\n".join(lines + (["", *notes] if notes else []))


def report(results: list[tuple[Mutant, str, str]], count: int, seed: int, limit_s: float,
           seconds: float | None = None) -> str:
    """:func:`table` under a line naming the run: mutants run of ``count``, catalogue
    ``seed``, time limit, wall seconds (``None``: a partial table of a run still going) and
    the machine."""
    done = f"{seconds:.0f} s" if seconds is not None else "partial, still running"
    return (f"{len(results)} of {count} mutants, seed {seed}, {limit_s:.0f} s limit each; "
            f"{done}; {machine()}\n\n{table(results)}\n")


def main(argv: list[str] | None = None) -> None:
    """Command line: see the module docstring."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--mutants", type=int, default=320)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--limit-s", type=float, default=60.0)
    parser.add_argument("--markdown", type=Path,
                        help="also write the table here (a file of its own: it is replaced)")
    parser.add_argument("--only", nargs="+", help="run only these mutants (by name)")
    args = parser.parse_args(argv)
    print(machine())
    start = time.perf_counter()
    results = []
    only = set(args.only) if args.only else None
    for m, outcome, detail in fuzz(args.mutants, args.seed, args.limit_s, only=only):
        results.append((m, outcome, detail))
        print(f"{len(results):4d} {m.name}: {outcome} {detail}", flush=True)
        if args.markdown and len(results) % 20 == 0:  # a partial table survives a cut run
            write_text_atomic(args.markdown, report(results, args.mutants, args.seed,
                                                    args.limit_s))
    text = report(results, args.mutants, args.seed, args.limit_s, time.perf_counter() - start)
    print(text, end="")
    if args.markdown:
        write_text_atomic(args.markdown, text)


if __name__ == "__main__":
    run_main(main)
