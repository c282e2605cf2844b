"""The ``unic`` command: one entry point over every stage of the platform.

Each command imports its stage inside its body, so ``unic --help`` stays instant, and nothing
here imports a stage at module level, so that :func:`main` can first check that the stage
packages are the installed ones. Expected faults (:class:`store.errors.UnicError`) and usage
errors print one ``error:`` line and exit with the error's code (2 for usage and config
errors, 1 for data faults); anything else is a bug and keeps its traceback. Long runs log to
a file beside their outputs (:mod:`unic_platform.logs`).
"""

from __future__ import annotations

import contextlib
import functools
import importlib.util
import sys
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer
from typer.core import TyperArgument, TyperCommand

if TYPE_CHECKING:
    from typer._click.formatting import HelpFormatter  # typer's own copy of click

    from ingest.config import IngestConfig
    from unic.config import TrainConfig
    from unic.train import RunResult
    from unic_platform.live import WebViewer

STAGES = ("store", "configs", "record", "ingest", "unic", "evaluate", "reports")
"""The stage packages, installed beside this one (see :func:`shadowing_folder`)."""


class _Command(TyperCommand):
    """A command whose help names its arguments in capitals, ``unic info [OPTIONS] STORE``
    (typer writes a required argument as ``{store}`` and adds its type, ``<list[Path]>``)."""

    def collect_usage_pieces(self, ctx: typer.Context) -> list[str]:
        pieces = [self.options_metavar] if self.options_metavar else []
        return pieces + [_argument_name(p) for p in self.get_params(ctx)
                         if isinstance(p, TyperArgument)]

    def format_options(self, ctx: typer.Context, formatter: HelpFormatter) -> None:
        params = self.get_params(ctx)
        arguments = [(_argument_name(p), p.help or "") for p in params
                     if isinstance(p, TyperArgument)]
        options = [r for p in params if not isinstance(p, TyperArgument)
                   and (r := p.get_help_record(ctx)) is not None]
        for title, rows in (("Arguments", arguments), ("Options", options)):
            if rows:
                with formatter.section(title):
                    formatter.write_dl(rows)


def _argument_name(param: TyperArgument) -> str:
    name = (param.metavar or param.name or "").upper() + ("..." if param.nargs != 1 else "")
    return name if param.required else f"[{name}]"

app = typer.Typer(
    name="unic",
    help="Record, ingest, train and benchmark UNIC extrinsic contact estimation.",
    add_completion=False,
    pretty_exceptions_enable=False,
    rich_markup_mode=None,
    context_settings={"help_option_names": ["-h", "--help"]},
)
command = functools.partial(app.command, cls=_Command)

Seed = Annotated[int, typer.Option(help="Seed of every random choice (recorded with the output).")]
Workers = Annotated[int, typer.Option(help="Parallel processes; 0 = one per core.")]


@app.callback(invoke_without_command=True)
def _root(
    ctx: typer.Context,
    version: Annotated[bool, typer.Option(
        "--version", help="Print the version and git commit, then exit.")] = False,
    quiet: Annotated[bool, typer.Option(
        "--quiet", "-q", help="Errors only: no progress bars, no warnings.")] = False,
    verbose: Annotated[bool, typer.Option(
        "--verbose", "-v", help="Also log each step of the work (what the log files hold).")
                       ] = False,
) -> None:
    """Record, ingest, train and benchmark UNIC extrinsic contact estimation.

    Long runs write a log file beside their outputs: STORE/ingest.log, RUNS/train.log,
    RESULTS/evaluate.log, OUT/demo.log.
    """
    from store.errors import ConfigError
    from store.provenance import tool_identity
    from unic_platform import logs

    if version:
        tool = tool_identity()
        typer.echo(f"{tool['tool']} {tool['tool_version']} (commit "
                   f"{tool['git_commit'] or 'unknown'})")
        raise typer.Exit()
    if quiet and verbose:
        raise ConfigError("--quiet and --verbose exclude each other")
    if ctx.invoked_subcommand is None:
        typer.echo(ctx.get_help())
        raise typer.Exit()
    logs.configure(logs.LEVELS["quiet" if quiet else "verbose" if verbose else "normal"])


@contextlib.contextmanager
def _progress(label: str, unit: str = "") -> Iterator:
    """A rich progress bar, shown from the first update on (never with ``--quiet``); yields
    ``update(done, total, info)``.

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

    from unic_platform.logs import quiet

    columns = (TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
               TextColumn("{task.fields[info]}"), TimeElapsedColumn(), TimeRemainingColumn())
    bar = Progress(*columns, disable=quiet())
    task = bar.add_task(label, total=None, info="")

    def update(done: int, total: int, info: object = "") -> None:
        if not bar.live.is_started:
            bar.start()
        bar.update(task, completed=done, total=total, info=f"{info} {unit}".strip())

    try:
        yield update
    finally:
        if bar.live.is_started:
            bar.stop()


@contextlib.contextmanager
def _stopping(server: WebViewer | None) -> Iterator[None]:
    """Stop ``server`` (a web viewer, or None) at the end, on Ctrl-C and on SIGTERM."""
    import signal

    previous = signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))
    try:
        yield
    except KeyboardInterrupt:
        pass
    finally:
        signal.signal(signal.SIGTERM, previous)
        if server is not None:
            server.stop()


@command()
def record(
    out: Annotated[Path, typer.Option(help="Output folder: one .mcap + sidecar per episode.")],
    preset: Annotated[str, typer.Option(help="Rig preset: tiny, demo, bench or paper.")] = "tiny",
    seed: Seed = 0,
    config: Annotated[Path | None, typer.Option(help="TOML file overriding the preset.")] = None,
    workers: Workers = 0,
    overwrite: Annotated[bool, typer.Option(help="Replace a recording already in OUT.")] = False,
) -> None:
    """Simulate the rig: MCAP episodes with annotation sidecars.

    One ROS 2 MCAP file per episode, the contact annotation beside it; resumable.
    """
    from record.sim import load_rig_config
    from record.sim.dataset import record_dataset

    cfg = load_rig_config(preset, config)
    with _progress("record", "frames") as update:
        summary = record_dataset(cfg, out, seed, preset=preset, overwrite=overwrite,
                                 workers=workers, progress=update)
    rate = summary.frames / summary.seconds if summary.seconds > 0 else 0.0
    typer.echo(f"recorded {summary.recorded} of {summary.episodes} episodes ({summary.frames} "
               f"frames, {rate:.0f} frames/s) into {summary.out}; "
               f"{summary.bytes / 1e6:.1f} MB in all")


@command()
def ingest(
    inputs: Annotated[list[Path], typer.Argument(
        metavar="INPUTS", help="Recording folders or files: .mcap files, rosbag2 folders, "
        "annotation sidecars.")],
    store: Annotated[Path, typer.Option(help="Store folder (created if missing).")],
    config: Annotated[Path | None, typer.Option(
        help="TOML: topic mapping, sync, crop, sampling (default: configs/ingest).")] = None,
    seed: Seed = 0,
    workers: Workers = 0,
) -> None:
    """Robot logs + annotations into a new store version.

    Reads MCAP files and rosbag2 folders with their contact annotation sidecars and publishes
    a new version of the Parquet episode store. Files that cannot be ingested are reported
    one line each; the others are still ingested and the exit code is 1 (3 when one of them met
    an unexpected exception: a bug, its traceback in the log). The run is logged to
    STORE/ingest.log.
    """
    from ingest import load_ingest_config

    _run_ingest(inputs, store, load_ingest_config(config), seed, workers)


def _run_ingest(inputs: list[Path], store: Path, cfg: IngestConfig, seed: int,
                workers: int) -> None:
    """Ingest with a progress bar and the store's log file, then the summary table; exit code
    1 if any file failed, 3 if an unexpected exception (a bug) was met (each failure is logged
    as it happens, a bug's traceback in the log file)."""
    from rich.console import Console

    from ingest import ingest
    from store.writer import LOG
    from unic_platform.logs import run_log

    with run_log(store / LOG), _progress("ingest", "frames") as update:
        report = ingest(inputs, store, cfg, seed=seed, workers=workers, progress=update)
    Console().print(report.summary_table())
    typer.echo(report.message)
    if not report.ok:
        raise typer.Exit(report.exit_code)


@command()
def annotate(
    recordings: Annotated[list[Path], typer.Argument(
        metavar="RECORDING", help="Recordings or folders of them: .mcap files, rosbag2 "
        "folders, ROS 1 bags, session logs with a manifest.")],
    config: Annotated[Path | None, typer.Option(
        help="Ingest TOML: topic mapping and crop (default: configs/ingest).")] = None,
    frame: Annotated[int, typer.Option(help="Cloud to annotate, in stamp order.")] = 0,
    object_: Annotated[str | None, typer.Option("--object", help="Grasped object's name.")
                       ] = None,
    object_set: Annotated[str | None, typer.Option(help="seen or unseen.")] = None,
    contact_kind: Annotated[str | None, typer.Option(
        help="none, point, line, patch or chain (default: from the number of points).")] = None,
    contact_surface: Annotated[str | None, typer.Option(help="none, table or object.")] = None,
    no_contact: Annotated[bool, typer.Option(help="No contact: write no points.")] = False,
    annotator: Annotated[str, typer.Option(help="Who annotates (kept in the sidecar).")
                         ] = "unknown",
    redo: Annotated[bool, typer.Option(help="Replace existing sidecars.")] = False,
    points: Annotated[str | None, typer.Option(
        help='Without a window, one episode: "x,y,z; x,y,z" in metres, cloud frame.')] = None,
    csv: Annotated[Path | None, typer.Option(
        help="Without a window, many episodes: CSV with episode_id, object, object_set, "
        "contact_kind, contact_surface, points.")] = None,
    suggest: Annotated[Path | None, typer.Option(
        help="Run folder (unic train): show its predicted patch as candidate points.")] = None,
    accept: Annotated[bool, typer.Option(
        help="With --suggest: write the suggestion as it is, without a window.")] = False,
    queue: Annotated[Path | None, typer.Option(
        help="Run folder: list the unannotated episodes, most uncertain first, and exit.")
                     ] = None,
) -> None:
    """Pick each episode's contact points on its cloud.

    Opens open3d's point picker on one cloud per episode (cropped as ingest crops it):
    shift+click picks, shift+right-click undoes, q ends; with no point picked one key answers
    (n: no contact). Labels come from the options, else are asked. The sidecar is checked as
    ingest checks it, then written beside the recording. Episodes with a sidecar are skipped
    unless --redo.
    """
    from ingest import load_ingest_config
    from store.errors import ConfigError
    from unic_platform import annotate as tool

    cfg = load_ingest_config(config)
    if queue is not None:
        for rank, e in enumerate(tool.queue(queue, recordings, cfg), start=1):
            typer.echo(f"{rank:4d}  {e.uncertainty:.3f} bits  {e.episode_id}  {e.source}")
        return
    if sum(x is not None for x in (points, csv)) + no_contact + accept > 1:
        raise ConfigError("--points, --csv, --no-contact and --accept exclude each other")
    if accept and suggest is None:
        raise ConfigError("--accept needs --suggest RUN")
    opts = tool.AnnotateOptions(frame, object_, object_set, contact_kind, contact_surface,
                                no_contact, annotator, redo, points, csv, suggest, accept)
    summary = tool.annotate(recordings, cfg, opts, lambda q, d: typer.prompt(q, default=d))
    for line in summary.skipped:
        typer.echo(f"skipped {line}")
    typer.echo(f"wrote {len(summary.written)} sidecars, skipped {len(summary.skipped)} "
               f"episodes ({summary.seconds:.1f} s)")


@command()
def info(store: Annotated[Path, typer.Argument(
        metavar="STORE", help="Store folder or one of its versions.")]) -> None:
    """Table I counts and quality figures of a store.

    Episodes and frames per split and subset (the paper's Table I), quality per split and
    synchronisation per stream.
    """
    from rich.console import Console

    from store import describe, open_store

    console = Console()
    for table in describe(open_store(store)):
        console.print(table)


@command()
def verify(store: Annotated[Path, typer.Argument(
        metavar="STORE", help="Store folder.")]) -> None:
    """Check every version of a store against its content digests.

    Each file of each version is compared with the size and SHA-256 its dataset.json
    records (frames chunks per row group too). Prints one line per damaged file, naming the
    version, the file and its episodes (a chunk shared by several versions is named for
    each), and exits 1; exits 0 when nothing is damaged.
    """
    from store.errors import DataError
    from store.reader import verify_store
    from store.writer import VERSIONS

    if not (store / VERSIONS).is_dir():
        raise DataError(f"{store}: not a store (no {VERSIONS}/ folder)")
    checked, undigested, damage = verify_store(store)
    for folder in undigested:
        typer.echo(f"warning: {folder}: written before content digests; not checked",
                   err=True)
    for d in damage:
        typer.echo(f"damaged: {d.message}", err=True)
    typer.echo(f"{store}: {len(checked)} versions checked, "
               f"{len({d.folder / d.file for d in damage})} damaged files")
    if damage:
        raise typer.Exit(1)


@command()
def export(
    store: Annotated[Path, typer.Argument(
        metavar="STORE", help="Store folder or one of its versions.")],
    out: Annotated[Path, typer.Option(help="Folder to write (must not exist yet).")],
    format_: Annotated[str, typer.Option("--format", help="Dataset layout: lerobot.")
                       ] = "lerobot",
) -> None:
    """Write a store in another dataset layout (LeRobot v3.0).

    lerobot: LeRobotDataset v3.0 (meta/info.json, meta/stats.json, meta/tasks.parquet,
    meta/episodes/, data/), episodes of the train split first.
    """
    from store import open_store
    from store.export import export_store

    summary = export_store(open_store(store), out, format_)
    typer.echo(f"exported {summary.episodes} episodes ({summary.frames} frames) of "
               f"{summary.source} as {summary.format} into {summary.out}")


@command()
def train(
    store: Annotated[Path, typer.Option(help="Store folder to train from.")],
    out: Annotated[Path, typer.Option(help="Runs folder: one <method>/seed<k>/ per run.")],
    method: Annotated[list[str] | None, typer.Option(
        metavar="<method>",
        help="Method: unic, unic_nomask, e2e, visual (repeatable; default: all four).")] = None,
    seed: Annotated[list[int] | None, typer.Option(
        metavar="<int>", help="Seed (repeatable; default: 0).")] = None,
    preset: Annotated[str | None, typer.Option(
        help="Protocol preset of configs/train: tiny, demo, bench, paper.")] = None,
    config: Annotated[Path | None, typer.Option(help="Protocol TOML file.")] = None,
    set_: Annotated[list[str] | None, typer.Option(
        "--set", metavar="<key=value>",
        help="Override a config value, e.g. --set model.width=32 (repeatable).")] = None,
    resume: Annotated[bool, typer.Option(help="Continue existing runs.")] = False,
    allow_new_data: Annotated[bool, typer.Option(
        help="With --resume: continue runs on a newer store version (both recorded).")
    ] = False,
    debug: Annotated[bool, typer.Option(help="A couple of epochs of a few steps.")] = False,
    progress: Annotated[bool, typer.Option(help="Show a progress bar.")] = True,
) -> None:
    """Train UNIC and its baselines, several seeds.

    Prints each run's validation summary. Under torchrun the same command trains data
    parallel: torchrun --nproc-per-node 2 -m unic_platform train ... The run is logged to
    RUNS/train.log, every validation included (shown with unic --verbose train).
    """
    from rich.console import Console

    from unic.config import METHODS, load_train_config, parse_overrides, resolve
    from unic.validate import grid_table

    overrides = parse_overrides(set_ or [])
    if debug:
        overrides["debug"] = True
    cfg = load_train_config(preset, config, overrides)
    results = _run_train(store, method or list(METHODS), seed or [0], out, cfg, resume,
                         progress, allow_new_data)
    console = Console()
    for r in results:
        last = resolve(cfg, r.method).val_last_k
        console.print(grid_table(r.summary, f"{r.method} seed {r.seed}: mean of the last "
                                 f"{last} validations"))
        typer.echo(f"{r.method} seed {r.seed}: {r.run_dir}")


def _run_train(store: Path, methods: Sequence[str], seeds: Sequence[int], out: Path,
               cfg: TrainConfig, resume: bool, progress: bool = True,
               allow_new_data: bool = False) -> list[RunResult]:
    """Train with a progress bar and the runs folder's log file; the finished runs."""
    from unic.train import train_runs
    from unic_platform.logs import run_log

    with run_log(out / "train.log"), _progress("train") as update:
        return train_runs(store, methods, seeds, out, cfg, resume=resume,
                          progress=update if progress else None,
                          allow_new_data=allow_new_data)


@command()
def evaluate(
    runs: Annotated[Path, typer.Argument(
        metavar="RUNS", help="Runs folder written by unic train.")],
    out: Annotated[Path, typer.Option(help="Results folder.")],
    store: Annotated[Path | None, typer.Option(
        help="Store (default: the one the runs were trained on).")] = None,
    passes: Annotated[int, typer.Option(help="Timed forward passes per condition.")] = 100,
    replay: Annotated[list[str] | None, typer.Option(
        metavar="<method>",
        help="Method whose replays to write (repeatable; default: unic).")] = None,
    device: Annotated[str, typer.Option(help="cpu, cuda or cuda:N.")] = "cpu",
) -> None:
    """Metric tables, inference timing and replays of runs.

    Metrics per subset and missing modality, batch-1 inference timing and Rerun replays of
    validation episodes. The run is logged to RESULTS/evaluate.log.
    """
    import json

    folder = _run_evaluate(runs, out, store, passes, replay or None, device)
    summary = json.loads((folder / "evaluation.json").read_text())
    for method, reason in summary["replays_skipped"].items():
        typer.echo(f"no replay for {method}: {reason}")
    written = len(summary["replays"])
    typer.echo(f"results in {folder}; {written} replay{'s' * (written != 1)} in "
               f"{folder / 'replays'}")


def _run_evaluate(runs: Path, out: Path, store: Path | None = None, passes: int = 100,
                  replay: Sequence[str] | None = None, device: str = "cpu") -> Path:
    """Evaluate with a progress bar and the results folder's log file; the results folder."""
    from evaluate.runner import evaluate_runs
    from unic_platform.logs import run_log

    with run_log(out / "evaluate.log"), _progress("evaluate") as update:
        return evaluate_runs(runs, out, store, timing_passes=passes, replay_methods=replay,
                             device=device, progress=update)


@command()
def report(
    results: Annotated[Path, typer.Argument(
        metavar="RESULTS", help="Results folder written by unic evaluate.")],
    out: Annotated[Path | None, typer.Option(help="Output folder (default: RESULTS/report).")
                   ] = None,
    format_: Annotated[str, typer.Option("--format", help="Comma-separated: md, tex, html.")
                       ] = "md,tex,html",
) -> None:
    """The paper's benchmark tables from evaluation results.

    Markdown, LaTeX (booktabs) and HTML with plots, beside the paper's numbers.
    """
    from reports import render_report

    for path in render_report(results, out or results / "report", format_.split(",")):
        typer.echo(str(path))


@command()
def view(
    recording: Annotated[Path, typer.Argument(
        metavar="FILE", help="An .rrd replay (or .mcap file).")],
    web: Annotated[bool, typer.Option(
        help="Serve Rerun's web viewer on 127.0.0.1 instead (no display needed).")] = False,
    port: Annotated[int, typer.Option(help="Web viewer port (--web; 0: a free one).")] = 9090,
) -> None:
    """Open a replay in the Rerun viewer: a desktop window, or a browser with --web."""
    import os
    import subprocess

    from store.errors import ConfigError, DataError

    if not recording.exists():
        raise DataError(f"{recording}: no such file")
    if not recording.is_file() or recording.suffix not in (".rrd", ".mcap"):
        raise DataError(f"{recording}: not an .rrd or .mcap file")
    if web:
        from unic_platform.live import serve_web_viewer

        server = serve_web_viewer(web_port=port, recording=recording)
        typer.echo(f"open {server.url} (served on 127.0.0.1 only; Ctrl-C stops it)")
        with _stopping(server):
            server.wait()
        return
    if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY")
                                                 or os.environ.get("WAYLAND_DISPLAY")):
        raise ConfigError("no display to open the viewer on (DISPLAY and WAYLAND_DISPLAY are "
                          "unset); use unic view --web and a browser")
    raise typer.Exit(subprocess.call([sys.executable, "-m", "rerun", str(recording)]))


@command()
def live(
    run: Annotated[Path, typer.Argument(help="Run folder or checkpoint of a trained model.")],
    recording: Annotated[Path | None, typer.Argument(
        help="An .mcap file or rosbag2 folder to replay (or, with --follow, a growing .mcap "
             "file).")] = None,
    follow: Annotated[bool, typer.Option(
        help="Follow a growing MCAP file like tail -f (ends at its footer or --idle).")] = False,
    ros: Annotated[bool, typer.Option(help="Subscribe to the topics over ROS 2 (rclpy).")] = False,
    speed: Annotated[float, typer.Option(
        help="Replay speed: 1 = the recorded rate, 0 = as fast as the model serves.")] = 1.0,
    out: Annotated[Path | None, typer.Option(help="Write the predictions to this .mcap file.")
                   ] = None,
    viewer: Annotated[bool, typer.Option(help="Stream to a Rerun viewer it spawns.")] = False,
    web: Annotated[bool, typer.Option(
        help="Stream to Rerun's web viewer, served on 127.0.0.1.")] = False,
    rrd: Annotated[Path | None, typer.Option(
        help="Save the Rerun stream to this .rrd file (instead of a viewer).")] = None,
    config: Annotated[Path | None, typer.Option(
        help="Ingest TOML: topic mapping, sync tolerance (default: configs/ingest).")] = None,
    transform: Annotated[Path | None, typer.Option(
        help="JSON file of a 4 x 4 rigid transform from the cloud's frame to --frame-id.")
                         ] = None,
    frame_id: Annotated[str | None, typer.Option(
        help="Frame of the predictions after --transform (e.g. base_link).")] = None,
    queue: Annotated[int, typer.Option(help="Frames waiting for the model at most.")] = 2,
    max_wait: Annotated[float, typer.Option(
        help="ms a cloud waits for the other streams at most.")] = 20.0,
    idle: Annotated[float, typer.Option(help="--follow: s without growth that end it.")] = 5.0,
    backend: Annotated[str | None, typer.Option(
        help="Inference backend: onnx, trace or eager (default: onnx on the CPU).")] = None,
    device: Annotated[str, typer.Option(help="cpu, cuda or cuda:N.")] = "cpu",
    threads: Annotated[int, typer.Option(
        help="CPU threads per frame (onnx backend); 2 is fastest on 2 cores when nothing "
             "else runs beside it.")] = 1,
) -> None:
    """Run a trained model on a stream (a replayed or growing log, or ROS 2) and publish its
    predictions (an MCAP file, a live Rerun view); prints p50/p99 latency per stage."""
    import json

    from ingest import load_ingest_config
    from store.config import merge
    from store.errors import ConfigError
    from unic.device import resolve_device
    from unic.infer import ContactEstimator, rigid_transform
    from unic_platform.live import (
        LiveConfig,
        McapSink,
        RerunSink,
        run_live,
        serve_web_viewer,
        source_for,
    )

    settings = merge(LiveConfig(), {"speed": speed, "queue": queue, "max_wait_ms": max_wait,
                                    "idle_s": idle}, "options")
    if (transform is None) != (frame_id is None):
        raise ConfigError("--transform and --frame-id go together")
    if rrd is not None and (viewer or web):
        raise ConfigError("--rrd saves the Rerun stream instead of a viewer: give it without "
                          "--viewer and --web")
    matrix = None
    if transform is not None:
        try:
            matrix = rigid_transform(json.loads(transform.read_text()), str(transform))
        except (OSError, ValueError) as exc:
            raise ConfigError(f"{transform}: not a JSON 4 x 4 rigid transform ({exc})") from None
    cfg = load_ingest_config(config)
    source = source_for(recording, cfg, settings, follow, ros)
    # run_live warms up every set of missing modalities, this one included
    estimator = ContactEstimator.load(run, resolve_device(device), backend,  # type: ignore[arg-type]
                                      warm_up=False, threads=threads)
    sinks: list = []
    server = None
    if web:
        server = serve_web_viewer()
        sinks.append(RerunSink(url=server.grpc))
        typer.echo(f"open {server.url} (served on 127.0.0.1 only)")
    elif viewer or rrd is not None:
        sinks.append(RerunSink(viewer=viewer, save=rrd))
    if out is not None:
        sinks.append(McapSink(out, {"checkpoint": str(run), "backend": estimator.backend,
                                    "source": str(recording or "ros2")}))
    typer.echo(f"serving {estimator.checkpoint.meta.get('method')} ({estimator.backend}, "
               f"preprocessing from the {estimator.preprocess_source}) on "
               f"{recording or 'ROS 2'}")
    with _stopping(server):
        report = run_live(estimator, source, sinks, cfg, settings, matrix, frame_id)
        typer.echo(report.summary())
        if out is not None:
            typer.echo(f"predictions in {out}")
        if server is not None:
            typer.echo("the stream has ended; still serving the viewer (Ctrl-C stops it)")
            server.wait()


@command()
def demo(
    out: Annotated[Path, typer.Option(help="Folder for every stage's output.")] = Path("demo-out"),
    preset: Annotated[str, typer.Option(help="Rig preset to simulate.")] = "demo",
    protocol: Annotated[str, typer.Option(help="Training protocol preset.")] = "demo",
    seed: Seed = 0,
    workers: Workers = 0,
) -> None:
    """Every stage end to end on a simulated dataset.

    Simulates, ingests, trains the four methods, evaluates, reports and writes replays.
    Re-running reuses the recording, store and finished runs. The run is logged to
    OUT/demo.log, each stage also to its own log.
    """
    import logging

    from rich.console import Console

    from ingest import load_ingest_config
    from record.sim import load_rig_config
    from record.sim.dataset import record_dataset
    from reports import render_report
    from unic.config import METHODS, load_train_config
    from unic_platform.logs import run_log

    rig, ingest_cfg, train_cfg = (load_rig_config(preset), load_ingest_config(),
                                  load_train_config(protocol))  # a bad name fails before work
    console, log = Console(), logging.getLogger(__name__)
    folders = {name: out / name for name in ("recording", "store", "runs", "results", "report")}

    def stage(title: str) -> None:
        console.rule(title)
        log.info("%s", title)

    with run_log(out / "demo.log"):
        stage(f"1/5 record the '{preset}' preset")
        with _progress("record", "frames") as update:
            record_dataset(rig, folders["recording"], seed, preset=preset, workers=workers,
                           reuse=True, progress=update)
        stage("2/5 ingest")
        _run_ingest([folders["recording"]], folders["store"], ingest_cfg, seed, workers)
        stage(f"3/5 train {', '.join(METHODS)} ('{protocol}' protocol)")
        _run_train(folders["store"], list(METHODS), [seed], folders["runs"], train_cfg,
                   resume=True)
        stage("4/5 evaluate")
        _run_evaluate(folders["runs"], folders["results"])
        stage("5/5 report")
        written = render_report(folders["results"], folders["report"])
    replays = sorted((folders["results"] / "replays").glob("*.rrd"))
    typer.echo("report: " + ", ".join(str(p) for p in written))
    typer.echo("replays: " + ", ".join(str(p) for p in replays))
    if replays:
        typer.echo(f"open one with: unic view {replays[0]}")


def shadowing_folder() -> tuple[str, Path] | None:
    """The stage package hidden from this interpreter and what hides it, else None.

    Under ``python -m unic_platform`` and ``torchrun -m unic_platform`` the current folder
    comes first on ``sys.path``, so a folder named ``store/`` (or ``record``, ``ingest``,
    ``unic``, ``evaluate``, ``reports``, ``configs``) there is imported instead of the
    installed package, even an empty one (as a namespace package). A stage is the installed
    one when it lies beside this package.
    """
    home = Path(__file__).resolve().parent.parent
    for name in STAGES:
        spec = importlib.util.find_spec(name)
        if spec is None:
            continue  # not installed at all: the import names it
        if spec.origin is None:  # a namespace package: a plain folder
            found = Path(next(iter(spec.submodule_search_locations or [name])))
        else:
            origin = Path(spec.origin)
            found = origin.parent if origin.name == "__init__.py" else origin
        if found.resolve() != home / name:
            return name, found
    return None


def main(argv: list[str] | None = None) -> None:
    """Console entry point (and ``python -m unic_platform``): run the app, turning expected
    faults and usage errors into one ``error:`` line.

    A folder of the current directory that shadows a stage package is refused first (exit
    code 2): importing the stages would fail on it with a confusing message.
    """
    shadow = shadowing_folder()
    if shadow is not None:
        name, found = shadow
        sys.stderr.write(f"error: {found} hides the installed '{name}' package (under python "
                         "-m the current folder comes first on the import path); run unic "
                         "from another folder, or rename it\n")
        sys.exit(2)
    from store.errors import UnicError

    try:
        code = app(args=argv, prog_name="unic", standalone_mode=False)
    except UnicError as exc:
        typer.echo(f"error: {exc}", err=True)
        sys.exit(exc.exit_code)
    except typer.TyperException as exc:  # usage: unknown command or option, a bad value
        hint = f"; see '{exc.ctx.command_path} --help'" if getattr(exc, "ctx", None) else ""
        typer.echo(f"error: {exc.format_message().rstrip('.')}{hint}", err=True)
        sys.exit(exc.exit_code)
    except typer.Abort:
        typer.echo("error: aborted", err=True)
        sys.exit(1)
    sys.exit(code if isinstance(code, int) else 0)
