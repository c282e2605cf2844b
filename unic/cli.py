"""The ``unic`` command: one entry point over every stage of the platform.

Each command imports its stage inside its body, so ``unic --help`` stays instant. Expected
faults (:class:`store.errors.UnicError`) print one ``error:`` line and exit with the error's
code (2 for usage and config errors, 1 for data faults); anything else is a bug and keeps its
traceback.
"""

from __future__ import annotations

import contextlib
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Annotated

import typer

app = typer.Typer(
    name="unic",
    help="Record, ingest, train and benchmark UNIC extrinsic contact estimation.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)

Seed = Annotated[int, typer.Option(help="Seed of every random choice (recorded with the output).")]
Workers = Annotated[int, typer.Option(help="Parallel processes; 0 = one per core.")]


@app.callback()
def _root() -> None:
    """Record, ingest, train and benchmark UNIC extrinsic contact estimation."""


@contextlib.contextmanager
def _progress(label: str, unit: str = "") -> Iterator:
    """A rich progress bar, shown from the first update on; yields ``update(done, total, info)``.

    Starting it lazily keeps a command that fails its checks from drawing an empty bar.
    """
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    columns = (TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
               TextColumn("{task.fields[info]}"), TimeElapsedColumn(), TimeRemainingColumn())
    bar = Progress(*columns)
    task = bar.add_task(label, total=None, info="")

    def update(done: int, total: int, info: str = "") -> None:
        if not bar.live.is_started:
            bar.start()
        bar.update(task, completed=done, total=total, info=f"{info} {unit}".strip())

    try:
        yield update
    finally:
        if bar.live.is_started:
            bar.stop()


def _echo(text: str) -> None:
    typer.echo(text)


@app.command()
def record(
    out: Annotated[Path, typer.Option(help="Output folder: one .mcap + sidecar per episode.")],
    preset: Annotated[str, typer.Option(help="Rig preset: tiny, demo, bench or paper.")] = "tiny",
    seed: Seed = 0,
    config: Annotated[Path | None, typer.Option(help="TOML file overriding the preset.")] = None,
    workers: Workers = 0,
    overwrite: Annotated[bool, typer.Option(help="Replace a recording already in OUT.")] = False,
) -> None:
    """Simulate the rig and record episodes as ROS 2 MCAP files, with annotation sidecars."""
    from record import load_rig_config
    from record.sim.dataset import record_dataset

    cfg = load_rig_config(preset, config)
    with _progress("record", "frames") as update:
        summary = record_dataset(cfg, out, seed, preset=preset, overwrite=overwrite,
                                 workers=workers, progress=lambda d, t, f: update(d, t, f"{f}"))
    rate = summary.frames / summary.seconds if summary.seconds > 0 else 0.0
    _echo(f"recorded {summary.recorded} of {summary.episodes} episodes ({summary.frames} frames, "
          f"{rate:.0f} frames/s) into {summary.out}; {summary.bytes / 1e6:.1f} MB in all")


@app.command()
def ingest(
    inputs: Annotated[list[Path], typer.Argument(help="Recording folders or files: .mcap files, "
                                                 "rosbag2 folders, annotation sidecars.")],
    store: Annotated[Path, typer.Option(help="Store folder (created if missing).")],
    config: Annotated[Path | None, typer.Option(
        help="TOML: topic mapping, sync, crop, sampling (default: configs/ingest).")] = None,
    seed: Seed = 0,
    workers: Workers = 0,
) -> None:
    """Turn robot logs + contact annotations into a new version of the Parquet episode store.

    Files that cannot be ingested are reported one line each; the others are still ingested
    and the exit code is 1.
    """
    from rich.console import Console

    from ingest import ingest as run_ingest
    from ingest import load_ingest_config

    cfg = load_ingest_config(config)
    with _progress("ingest", "frames") as update:
        report = run_ingest(inputs, store, cfg, seed=seed, workers=workers,
                            progress=lambda d, t, f: update(d, t, f"{f}"))
    Console().print(report.summary_table())
    _echo(report.message)
    for failure in report.failed:
        typer.echo(f"error: {failure.message}", err=True)
    if not report.ok:
        raise typer.Exit(1)


@app.command()
def info(store: Annotated[Path, typer.Argument(help="Store folder or one of its versions.")]
         ) -> None:
    """Episodes and frames per split and subset (the paper's Table I) and quality figures."""
    from rich.console import Console

    from store import describe, open_store

    console = Console()
    for table in describe(open_store(store)):
        console.print(table)


def main(argv: list[str] | None = None) -> None:
    """Console entry point: run the app, turning expected faults into one-line errors.

    Usage errors are typer's own (exit code 2); a :class:`UnicError` from a stage prints
    ``error: <message>`` and exits with its code.
    """
    from store.errors import UnicError

    try:
        app(args=argv, prog_name="unic")
    except UnicError as exc:
        typer.echo(f"error: {exc}", err=True)
        sys.exit(exc.exit_code)
