"""What every benchmark prints about the machine it ran on, how it stops on an expected fault,
how it writes its figures (with the machine and the settings they were measured with), the
runs and the train-frame sample the run analyses score, and an ingest measured in a process of
its own."""

from __future__ import annotations

import argparse
import os
import platform
import re
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from store.atomic import write_json_atomic
from store.errors import DataError, UnicError
from store.provenance import cpu_model

if TYPE_CHECKING:
    from evaluate.runner import Run
    from unic.data import FrameSet

_RSS = re.compile(r"Maximum resident set size \(kbytes\): (\d+)")


def machine() -> str:
    """One line: CPU model, cores, memory, Python and OS."""
    cpu = cpu_model()
    try:
        mem = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2**30
    except (ValueError, OSError):
        mem = float("nan")
    return (f"{cpu}; {os.cpu_count()} cores; {mem:.0f} GiB; Python {platform.python_version()}; "
            f"{platform.system()} {platform.release()}")


def run_main(main: Callable[[], object]) -> None:
    """Run a benchmark's ``main`` as ``unic`` runs a command: an expected fault (a
    :class:`store.errors.UnicError`: a wrong folder, a bad store) ends it with one line
    ``error: <message>`` on stderr and the error's exit code (1 for data, 2 for usage), not a
    traceback."""
    try:
        main()
    except UnicError as exc:
        sys.stderr.write(f"error: {exc}\n")
        sys.exit(exc.exit_code)


def write_json(path: str | Path, figures: object) -> None:
    """Write a benchmark's ``figures`` to ``path`` as indented JSON, atomically, making its
    folder if it does not exist yet."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_json_atomic(path, figures)


def arguments(args: argparse.Namespace) -> dict[str, object]:
    """A benchmark's command-line arguments as JSON values (paths as text), its output file
    (``json``) left out: the settings (seed included) its figures were measured with."""
    def value(v: object) -> object:
        return [value(x) for x in v] if isinstance(v, list | tuple) else (
            str(v) if isinstance(v, Path) else v)

    return {k: value(v) for k, v in vars(args).items() if k != "json"}


def write_figures(path: str | Path, args: argparse.Namespace, **figures: object) -> None:
    """Write ``{"machine": ..., <every argument of args>, **figures}`` to ``path`` (as
    :func:`write_json`): the figures with the machine and the settings they were measured
    with. A figure named as an argument is a ``ValueError`` (it would hide the setting)."""
    settings = arguments(args)
    clash = sorted(figures.keys() & (settings.keys() | {"machine"}))
    if clash:
        raise ValueError(f"figure {clash[0]!r} has the name of a setting")
    write_json(path, {"machine": machine(), **settings, **figures})


def runs_of_seed(runs: Path, seed: int) -> list[Run]:
    """The finished runs of seed ``seed`` under ``runs`` (``evaluate.runner.find_runs``);
    none is a :class:`DataError` naming the seeds there are."""
    from evaluate.runner import find_runs

    found = find_runs(runs)
    mine = [r for r in found if r.seed == seed]
    if not mine:
        seeds = ", ".join(map(str, sorted({r.seed for r in found})))
        raise DataError(f"{runs} has no runs of seed {seed} (seeds: {seeds})")
    return mine


SAMPLE_SEED = 0
"""The seed of the train-frame sample that the run analyses score (``sample_frames``)."""


def sample_frames(frames: FrameSet, n: int) -> FrameSet:
    """``n`` frames of ``frames`` (all if fewer) drawn with :data:`SAMPLE_SEED`, in their
    order: the same sample for every run and every benchmark."""
    keep = np.random.default_rng(SAMPLE_SEED).permutation(len(frames))[:n]
    return frames.select(np.sort(keep))


def measured_ingest(inputs: list[Path], store: Path, workers: int,
                    *options: str) -> tuple[float, float]:
    """``unic ingest`` of ``inputs`` into ``store`` in a fresh process under ``/usr/bin/time
    -v`` (so that nothing this process did counts): its wall seconds (the process start
    included, about 2 s) and peak RSS in MB (the largest process of the run). GNU time writes
    its figures to a file of their own, so that the ingest's stderr is its own. A failed
    ingest stops the benchmark with the ingest's last line: it would not measure what is
    asked."""
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    with tempfile.TemporaryDirectory(prefix="unic-time-") as tmp:
        figures = Path(tmp) / "time.txt"
        start = time.perf_counter()
        done = subprocess.run(
            ["/usr/bin/time", "-v", "-o", str(figures), sys.executable, "-m", "unic_platform",
             "-q", "ingest", *map(str, inputs), "--store", str(store), "--workers",
             str(workers), *options],
            capture_output=True, text=True, env=env)
        seconds = time.perf_counter() - start
        timed = figures.read_text() if figures.is_file() else ""
    if done.returncode != 0:
        tail = done.stderr.strip().splitlines()[-1:] or ["no output"]
        raise SystemExit(f"error: unic ingest of {', '.join(map(str, inputs))} exited "
                         f"{done.returncode}: {tail[0].removeprefix('error: ')}")
    found = _RSS.search(timed)
    if found is None:
        raise SystemExit("error: /usr/bin/time -v gave no peak memory (GNU time is needed)")
    return seconds, int(found.group(1)) / 1024
