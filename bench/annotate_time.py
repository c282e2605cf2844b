"""Annotation time per episode with ``unic annotate``'s window, driven under Xvfb.

    python -m bench.annotate_time --episodes 8      # records the tiny preset into a temp folder

Steps: (1) record the ``tiny`` preset and copy its static-camera episodes without their
sidecars; (2) start Xvfb and run ``unic annotate FOLDER`` once for all of them, the labels
given as options (one object per batch, as a lab labels a session); (3) for each window, an
XTEST shift+click on the nearest point of the cloud (projected with the view's camera), then
``q``. Prints the machine and, per episode, the inputs given and the tool's own time: from
one window's close to the next window's first frame (reading the log, cropping, opening the
window), the click and close, and the sidecar written after its checks; the tool's start-up
(Python, imports and the first log, to the first window) apart. A person's looking and
aiming comes on top and is not measured here. Needs Xvfb and xdotool. Not a test: nothing
is asserted.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from bench.common import machine, run_main

DRAW_S = 0.5  # wait after a window maps before clicking (the first frame drawn)
SEED = 7  # the tiny preset's recording seed


def _x(env: dict, *args: str) -> str:
    return subprocess.run(["xdotool", *args], env=env, capture_output=True, text=True,
                          timeout=60).stdout


def _target(path: Path) -> tuple[int, int]:
    """Pixel of the front-most point of ``path``'s first cloud in the picker's view."""
    from ingest import load_ingest_config
    from ingest.annotator import load_cloud, view_camera
    from ingest.sources import discover

    cloud = load_cloud(discover([path]).sources[0], load_ingest_config())
    k, _ = view_camera(1024, 768)
    uv = cloud.xyz.astype(np.float64) @ k.T
    uv = uv[:, :2] / uv[:, 2:]
    inside = (uv[:, 0] > 50) & (uv[:, 0] < 974) & (uv[:, 1] > 50) & (uv[:, 1] < 718)
    i = int(np.flatnonzero(inside)[np.argmin(cloud.xyz[inside, 2])])
    return round(float(uv[i, 0])), round(float(uv[i, 1]))


def _lab(work: Path, count: int) -> list[Path]:
    """Record the tiny preset (:data:`SEED`) under ``work`` and copy up to ``count`` of its
    static-camera episodes, without their sidecars, into ``work / "lab"``; returns them."""
    from record.annotation import read_annotation
    from record.sim import load_rig_config
    from record.sim.dataset import record_dataset

    record_dataset(load_rig_config("tiny"), work / "rec", seed=SEED, preset="tiny")
    lab = work / "lab"
    lab.mkdir()
    for side in sorted((work / "rec").glob("*.contacts.json")):
        if read_annotation(side).mode == "static" and len(list(lab.iterdir())) < count:
            stem = side.name.removesuffix(".contacts.json")
            shutil.copy(work / "rec" / f"{stem}.mcap", lab)
    return sorted(lab.glob("*.mcap"))


def _drive(lab: Path, targets: list[tuple[int, int]]) -> tuple[str, float, list[float], float]:
    """Run ``unic annotate`` on ``lab`` under Xvfb, clicking ``targets`` (one per window, in
    order). Returns the tool's output, its start-up (s from its start to its first window:
    Python, imports, the first log), the waits (s from one window's close to the next
    window's first frame) and the whole run's seconds."""
    read, write = os.pipe()
    server = subprocess.Popen(["Xvfb", "-displayfd", str(write), "-screen", "0", "1280x1024x24"],
                              pass_fds=(write,), stderr=subprocess.DEVNULL)
    os.close(write)
    tool = None
    try:
        env = {**os.environ, "DISPLAY": ":" + os.fdopen(read).readline().strip(),
               "OMP_NUM_THREADS": "1"}
        start = time.perf_counter()
        tool = subprocess.Popen([sys.executable, "-m", "unic_platform", "annotate", str(lab),
                                 "--object", "mug", "--object-set", "seen", "--contact-kind",
                                 "point", "--contact-surface", "table", "--annotator", "bench"],
                                env=env, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                text=True)
        startup, waits, closed = float("nan"), [], None
        for u, v in targets:
            window = _x(env, "search", "--sync", "--name", "unic annotate").split()[0]
            if closed is None:
                startup = time.perf_counter() - start
            else:
                waits.append(time.perf_counter() - closed)
            time.sleep(DRAW_S)
            _x(env, "mousemove", str(u), str(v))
            _x(env, "keydown", "shift")
            _x(env, "click", "1")
            _x(env, "keyup", "shift")
            _x(env, "windowactivate", window)
            _x(env, "key", "q")
            while _x(env, "search", "--name", "unic annotate").strip() == window:
                time.sleep(0.02)
            closed = time.perf_counter()
        out, _ = tool.communicate(timeout=120)
        return out, startup, waits, time.perf_counter() - start
    finally:
        if tool is not None:
            tool.kill()
        server.terminate()


def main() -> None:
    """Record, annotate under Xvfb and print the measurement."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=8)
    args = parser.parse_args()
    print(machine())
    work = Path(tempfile.mkdtemp(prefix="annotate-time-"))
    try:
        episodes = _lab(work, args.episodes)
        out, startup, waits, total = _drive(work / "lab", [_target(p) for p in episodes])
        written = len(list((work / "lab").glob("*.contacts.json")))
    finally:
        shutil.rmtree(work, ignore_errors=True)
    n = len(episodes)
    ready = (f"next window ready {np.mean(waits):.2f} s (max {np.max(waits):.2f} s) after the "
             "last closed" if waits else "no second window")
    print(out.strip())
    print(f"{written} of {n} episodes (tiny preset, seed {SEED}) annotated in {total:.1f} s: "
          f"{total / n:.2f} s per episode ({(total - startup) / n:.2f} s after the tool's "
          f"start-up of {startup:.2f} s to its first window) with {DRAW_S} s of scripted "
          f"aiming; {ready}; inputs per episode: 1 shift+click, 1 key (q), no typing (labels "
          "given as options)")

if __name__ == "__main__":
    run_main(main)
