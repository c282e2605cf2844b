"""Ingest speed: frames/s, and ingest time against a raw MCAP read of the same files.

    python -m bench.ingest_speed --preset tiny                 # records into a temp folder
    python -m bench.ingest_speed --data data/paper --workers 2 # takes a recorded folder
    python -m bench.ingest_speed --data data/bench --session-gb 2  # one long session log

Steps: (1) record the preset unless ``--data`` holds recordings; (2) raw read: iterate every
message of every file with ``mcap``'s reader, no decoding, first in one process, then in a
pool of ``--workers`` processes (it also warms the page cache for the ingest); (3) ingest into
a fresh store; (4) the two design measurements behind docs/ingest.md: fpsample's bucket FPS
against open3d's ``farthest_point_down_sample`` on cropped clouds of the data, and the
``mcap_ros2`` decoder against the ``rosbags`` deserializer. Prints the machine and every
figure; ``--json`` also writes them, with the machine and the settings (seed, preset, ...).
Not a test: nothing is asserted.

``--session-gb N`` measures a session log instead: the recorded episodes are copied, one
after another (10 s apart in log time, as many times over as needed), into one MCAP file of
at least N GB with an episode manifest and a sidecar per episode; then the raw read of that
file, and its ingest (each episode read through the chunk index) in a fresh ``unic ingest``
process under ``/usr/bin/time -v``, whose peak memory (the largest process of the run) is
reported.
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import multiprocessing
import os
import shutil
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from bench.common import arguments, machine, measured_ingest, run_main, write_json


def record(preset: str, out: Path, seed: int) -> float:
    """Record ``preset`` into ``out``; seconds."""
    from record.sim import load_rig_config
    from record.sim.dataset import record_dataset

    start = time.perf_counter()
    record_dataset(load_rig_config(preset), out, seed=seed, preset=preset)
    return time.perf_counter() - start


def _count_messages(path: str) -> int:
    from mcap.reader import make_reader

    with Path(path).open("rb") as fh:
        return sum(1 for _ in make_reader(fh).iter_messages(log_time_order=False))


def raw_read(files: list[str], workers: int) -> tuple[float, int]:
    """Seconds to iterate every message of ``files`` undecoded, and the message count."""
    start = time.perf_counter()
    if workers <= 1:
        n = sum(_count_messages(f) for f in files)
    else:
        with cf.ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn")) \
                as pool:
            n = sum(pool.map(_count_messages, files, chunksize=8))
    return time.perf_counter() - start, n


def run_ingest(data: Path, store: Path, workers: int, seed: int) -> tuple[float, Any]:
    """Seconds of a full ingest of ``data`` into a new store, and its report."""
    from ingest import ingest, load_ingest_config

    start = time.perf_counter()
    report = ingest([data], store, load_ingest_config(), seed=seed, workers=workers)
    return time.perf_counter() - start, report


def _clouds(files: list[str], count: int) -> list[np.ndarray]:
    """Cropped clouds (N, 3) of the first cloud message of ``count`` files."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    from ingest.config import IngestConfig
    from ingest.decoders import cloud_columns
    from store.preprocess import crop

    cfg, out = IngestConfig(), []
    for f in files[:count]:
        with Path(f).open("rb") as fh:
            reader = make_reader(fh, decoder_factories=[DecoderFactory()])
            for _, _, _, msg in reader.iter_decoded_messages(topics=[cfg.topics["points"]]):
                out.append(crop(cloud_columns(msg), cfg.crop))
                break
    return out


def fps_compare(files: list[str], count: int = 20) -> dict[str, float]:
    """Mean ms per cloud of fpsample's bucket FPS and open3d's FPS, 1,024 points."""
    import fpsample
    import open3d as o3d

    clouds = [c for c in _clouds(files, count) if len(c) >= 1024]
    start = time.perf_counter()
    for c in clouds:
        fpsample.bucket_fps_kdline_sampling(c, 1024, 5, start_idx=0)
    fps_ms = (time.perf_counter() - start) / len(clouds) * 1e3
    pcs = [o3d.geometry.PointCloud(o3d.utility.Vector3dVector(c.astype(np.float64)))
           for c in clouds]
    start = time.perf_counter()
    for pc in pcs:
        pc.farthest_point_down_sample(1024)
    o3d_ms = (time.perf_counter() - start) / len(clouds) * 1e3
    return {"clouds": len(clouds), "points_in_crop_mean": float(np.mean([len(c) for c in
                                                                          clouds])),
            "fpsample_ms": fps_ms, "open3d_ms": o3d_ms, "speedup": o3d_ms / fps_ms}


def decoder_compare(path: str) -> dict[str, dict[str, float]]:
    """Microseconds per message of the mcap_ros2 decoder and the rosbags deserializer."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    from rosbags.typesys import Stores, get_typestore

    store, factory, by_type = get_typestore(Stores.ROS2_HUMBLE), DecoderFactory(), {}
    with Path(path).open("rb") as fh:
        for schema, _, msg in make_reader(fh).iter_messages():
            by_type.setdefault(schema.name, (schema, []))[1].append(msg.data)
    out = {}
    for name, (schema, datas) in by_type.items():
        decode = factory.decoder_for("cdr", schema)
        t = {}
        for label, fn in (("mcap_ros2_us", decode),
                          ("rosbags_us", lambda d, n=name: store.deserialize_cdr(d, n))):
            start = time.perf_counter()
            for _ in range(20):
                for d in datas:
                    fn(d)
            t[label] = (time.perf_counter() - start) / (20 * len(datas)) * 1e6
        out[name] = t
    return out


SESSION_GAP_NS = 10_000_000_000


def build_session(data: Path, out: Path, gigabytes: float) -> tuple[Path, int]:
    """One MCAP session log of at least ``gigabytes`` GB under ``out`` from the episodes of
    ``data`` (raw records copied, log times shifted), with its manifest and sidecars; returns
    the log and its episode count."""
    from dataclasses import replace as dc_replace

    from mcap.reader import make_reader
    from mcap.writer import CompressionType, Writer

    from record.annotation import read_annotation, sidecar_path, write_annotation

    out.mkdir(parents=True, exist_ok=True)
    path = out / "session.mcap"
    files = sorted(data.glob("*.mcap"))
    rows, offset, count = ["episode_id,start_ns,end_ns,annotation"], 0, 0
    target = gigabytes * 1e9
    with path.open("wb") as fh:
        writer = Writer(fh, compression=CompressionType.ZSTD, chunk_size=4 << 20)
        writer.start(profile="ros2", library="bench.ingest_speed")
        schemas: dict[str, int] = {}
        channels: dict[str, int] = {}
        while fh.tell() < target:
            for f in files:
                if fh.tell() >= target:
                    break
                episode = f"session-{count:05d}"
                first = last = None
                with f.open("rb") as src:
                    for schema, channel, msg in make_reader(src).iter_messages(
                            log_time_order=True):
                        if schema.name not in schemas:
                            schemas[schema.name] = writer.register_schema(
                                schema.name, schema.encoding, schema.data)
                        if channel.topic not in channels:
                            channels[channel.topic] = writer.register_channel(
                                channel.topic, channel.message_encoding,
                                schemas[schema.name])
                        if first is None:
                            first = msg.log_time
                        t = msg.log_time - first + offset
                        last = t
                        writer.add_message(channels[channel.topic], t, msg.data, t)
                if first is None:
                    continue
                ann = read_annotation(sidecar_path(f))
                side = out / f"{episode}.contacts.json"
                write_annotation(side, dc_replace(ann, episode_id=episode))
                rows.append(f"{episode},{offset},{last},{side.name}")
                offset = last + SESSION_GAP_NS
                count += 1
        writer.finish()
    (out / "session.episodes.csv").write_text("\n".join(rows) + "\n")
    return path, count


def session(args: argparse.Namespace, tmp: Path, figures: dict[str, Any]) -> None:
    """The session-log measurement (``--session-gb``) into ``figures``: the ingest runs in a
    process of its own, so that its peak memory is not this process's (which built the log
    and read it raw)."""
    from store import open_store

    data = args.data or tmp / "data"
    if not (data.is_dir() and any(data.glob("*.mcap"))):
        figures["record_s"] = record(args.preset, data, args.seed)
    start = time.perf_counter()
    log, episodes = build_session(data, tmp / "session", args.session_gb)
    figures.update(build_s=time.perf_counter() - start, files=1, episodes=episodes,
                   bytes=log.stat().st_size)
    figures["raw_read_1_s"], figures["messages"] = raw_read([str(log)], 1)
    seconds, rss = measured_ingest([log], tmp / "store", args.workers, "--seed",
                                   str(args.seed))
    stored = open_store(tmp / "store").episodes
    frames = int(stored["frames"].sum())
    figures.update(ingest_s=seconds, frames=frames, frames_per_s=frames / seconds,
                   added=len(stored), ratio_to_raw_read_1=seconds / figures["raw_read_1_s"],
                   peak_rss_mb=rss)


def main() -> None:
    """Command line: record if needed, measure, print (and with --json write) the figures."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="tiny", help="rig preset to record if no --data")
    parser.add_argument("--data", type=Path, help="recorded folder (recorded into if empty)")
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", type=Path, help="also write the figures here")
    parser.add_argument("--session-gb", type=float,
                        help="measure one session log of at least this many GB instead")
    parser.add_argument("--tmp", type=Path, help="work folder (default: a temporary one)")
    args = parser.parse_args()

    tmp = Path(tempfile.mkdtemp(prefix="unic-bench-", dir=args.tmp))
    figures: dict[str, Any] = {"machine": machine(), **arguments(args)}
    if args.session_gb:
        try:
            session(args, tmp, figures)
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
        _print_session(figures)
        if args.json:
            write_json(args.json, figures)
        return
    try:
        data = args.data or tmp / "data"
        if not (data.is_dir() and any(data.glob("*.mcap"))):
            figures["record_s"] = record(args.preset, data, args.seed)
        files = sorted(str(p) for p in data.glob("*.mcap"))
        figures["files"], figures["bytes"] = len(files), sum(Path(f).stat().st_size for f in files)
        figures["raw_read_1_s"], figures["messages"] = raw_read(files, 1)
        figures[f"raw_read_{args.workers}_s"], _ = raw_read(files, args.workers)
        seconds, report = run_ingest(data, tmp / "store", args.workers, args.seed)
        frames = report.frames_added
        figures.update(ingest_s=seconds, frames=frames, frames_per_s=frames / seconds,
                       failed=len(report.failed),
                       ratio_to_raw_read_1=seconds / figures["raw_read_1_s"],
                       ratio_to_raw_read_workers=seconds / figures[f"raw_read_{args.workers}_s"])
        figures["fps"] = fps_compare(files)
        figures["decoders"] = decoder_compare(files[0])
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    _print(figures)
    if args.json:
        write_json(args.json, figures)


def _print_session(figures: dict[str, Any]) -> None:
    print(f"machine: {figures['machine']}")
    print(f"session log: {figures['bytes'] / 1e9:.2f} GB, {figures['episodes']} episodes, "
          f"{figures['messages']} messages (built in {figures['build_s']:.0f} s)")
    print(f"raw mcap read (no decoding): {figures['raw_read_1_s']:.1f} s")
    print(f"ingest ({figures['workers']} workers, a process of its own): "
          f"{figures['ingest_s']:.1f} s, {figures['frames']} frames, "
          f"{figures['frames_per_s']:.0f} frames/s, {figures['added']} episodes; "
          f"{figures['ratio_to_raw_read_1']:.1f}x the raw read")
    print(f"peak RSS: {figures['peak_rss_mb']:.0f} MB (the largest process of the ingest)")


def _print(figures: dict[str, Any]) -> None:
    w = figures["workers"]
    print(f"machine: {figures['machine']}")
    print(f"data: {figures['files']} files, {figures['bytes'] / 1e6:.0f} MB, "
          f"{figures['messages']} messages")
    print(f"raw mcap read (no decoding): {figures['raw_read_1_s']:.2f} s in 1 process, "
          f"{figures[f'raw_read_{w}_s']:.2f} s in {w}")
    print(f"ingest ({w} workers): {figures['ingest_s']:.2f} s, {figures['frames']} frames, "
          f"{figures['frames_per_s']:.0f} frames/s, {figures['failed']} failed")
    print(f"ingest / raw read: {figures['ratio_to_raw_read_1']:.1f}x (1 process), "
          f"{figures['ratio_to_raw_read_workers']:.1f}x ({w} processes)")
    f = figures["fps"]
    print(f"FPS to 1,024 of {f['points_in_crop_mean']:.0f} points ({f['clouds']} clouds): "
          f"fpsample bucket {f['fpsample_ms']:.2f} ms, open3d {f['open3d_ms']:.2f} ms "
          f"({f['speedup']:.1f}x)")
    for name, t in figures["decoders"].items():
        print(f"decode {name}: mcap_ros2 {t['mcap_ros2_us']:.1f} us, rosbags "
              f"{t['rosbags_us']:.1f} us")


if __name__ == "__main__":
    run_main(main)
