"""The `unic` command as a user meets it: help, one-line errors, and the demo end to end."""

from __future__ import annotations

import os
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import pytest

from tests.test_record_cli import assert_one_line_error, unic

COMMANDS = ("record", "annotate", "ingest", "info", "export", "train", "evaluate", "report",
            "view", "live", "demo")


def test_help_is_fast_and_lists_every_stage():
    start = time.perf_counter()
    done = unic("--help")
    assert done.returncode == 0
    for command in COMMANDS:
        assert command in done.stdout
    assert time.perf_counter() - start < 5.0  # lazy imports: no torch, open3d or polars
    probe = subprocess.run([sys.executable, "-c", "import unic_platform.cli, sys; "
                            "print(sorted(m for m in ('torch', 'open3d', 'polars') "
                            "if m in sys.modules))"], capture_output=True, text=True)
    assert probe.stdout.strip() == "[]"
    assert unic().stdout == done.stdout  # no command: the help


@pytest.mark.parametrize("command", ["", *COMMANDS])
def test_help_text_is_clean(command):
    """-h is --help; no typer type markers on flags or argument names, no reST markup."""
    args = [command] if command else []
    long, short = unic(*args, "--help"), unic(*args, "-h")
    assert long.returncode == short.returncode == 0 and long.stdout == short.stdout
    text = long.stdout
    usage = text.splitlines()[0]
    assert usage.startswith(f"Usage: unic {command}".rstrip() + " [OPTIONS]"), usage
    for marker in ("<bool>", "{", "}", "``", "list[", ":class:"):
        assert marker not in text, (marker, text)


def test_version_names_the_release_and_the_commit():
    done = unic("--version")
    assert done.returncode == 0
    with (Path(__file__).parents[1] / "pyproject.toml").open("rb") as fh:
        version = tomllib.load(fh)["project"]["version"]
    head = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True,
                          cwd=Path(__file__).parent).stdout.strip()
    assert done.stdout.startswith(f"unic-platform {version} (commit {head}")


def test_usage_errors_are_one_line():
    assert_one_line_error(unic("nope"), 2, "No such command 'nope'", "unic --help")
    assert_one_line_error(unic("evaluate"), 2, "Missing argument 'RUNS'",
                          "unic evaluate --help")
    assert_one_line_error(unic("train", "--store", "s", "--out", "r", "--seed", "x"), 2,
                          "'--seed'")
    assert_one_line_error(unic("--quiet", "--verbose", "info", "s"), 2, "exclude")


def test_expected_faults_are_one_line_errors(tmp_path, tiny_store):
    assert_one_line_error(unic("info", str(tmp_path)), 1, str(tmp_path), "not a store")
    assert_one_line_error(unic("evaluate", str(tmp_path), "--out", str(tmp_path / "r")), 1,
                          "no training runs")
    assert_one_line_error(unic("report", str(tmp_path)), 1, "missing")
    assert_one_line_error(unic("view", str(tmp_path / "none.rrd")), 1, "no such file")
    notes = tmp_path / "notes.txt"
    notes.write_text("x")
    assert_one_line_error(unic("view", str(notes)), 1, "not an .rrd")
    replay = tmp_path / "replay.rrd"
    replay.write_bytes(b"")
    if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        assert_one_line_error(unic("view", str(replay)), 2, "no display", "unic view --web")
    assert_one_line_error(unic("live", str(tmp_path), str(notes), "--frame-id", "base_link"), 2,
                          "--transform and --frame-id go together")
    assert_one_line_error(unic("live", str(tmp_path), "--viewer", "--rrd", "x.rrd"), 2,
                          "--rrd saves the Rerun stream instead of a viewer")
    assert_one_line_error(unic("live", str(tmp_path), "--speed", "-1"), 2, "speed >= 0")
    assert_one_line_error(unic("train", "--store", str(tiny_store), "--out", str(tmp_path),
                               "--method", "magic"), 2, "unknown method 'magic'")
    assert_one_line_error(unic("train", "--store", str(tiny_store), "--out", str(tmp_path),
                               "--set", "lr=-1"), 2, "lr")


def test_ingest_reports_a_bad_file_and_keeps_the_good_ones(tmp_path, tiny_recording):
    folder = tmp_path / "logs"
    folder.mkdir()
    good = sorted(tiny_recording.glob("*.mcap"))[:2]
    for f in good:
        for part in (f, f.with_name(f.stem + ".contacts.json")):
            (folder / part.name).write_bytes(part.read_bytes())
    (folder / "broken.mcap").write_bytes(b"not an mcap file at all")
    store = tmp_path / "store"
    done = unic("ingest", str(folder), "--store", str(store), "--workers", "1")
    assert done.returncode == 1
    errors = [line for line in done.stderr.splitlines() if line.startswith("error: ")]
    assert len(errors) == 1 and "broken.mcap" in errors[0]
    assert "+2 episodes" in done.stdout and "Traceback" not in done.stderr
    log = (store / "ingest.log").read_text().splitlines()  # the store's own log of the run
    assert log[0].startswith(f"# unic ingest {folder}") and "unic-platform" in log[0]
    assert any(" ERROR " in line and "broken.mcap" in line for line in log)
    assert "published version 1" in log[-1]
    again = unic("--quiet", "ingest", str(folder), "--store", str(store), "--workers", "1")
    assert again.returncode == 1 and again.stderr.count("broken.mcap") == 1  # errors stay
    assert "unchanged at version 1" in again.stdout
    assert len((store / "ingest.log").read_text().splitlines()) > len(log)  # appended
    verbose = unic("-v", "info", str(store))
    assert verbose.returncode == 0 and not verbose.stderr  # info logs nothing


def test_demo_runs_every_stage_end_to_end(tmp_path):
    out = tmp_path / "demo"
    done = unic("demo", "--out", str(out), "--preset", "tiny", "--protocol", "tiny",
                timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    report = out / "report" / "report.html"
    replays = sorted((out / "results" / "replays").glob("*.rrd"))
    assert report.is_file() and replays
    assert f"report: {out / 'report' / 'report.md'}" in done.stdout
    assert f"unic view {replays[0]}" in done.stdout
    for stage in ("recording", "store", "runs", "results"):
        assert (out / stage).is_dir()
    demo_log = (out / "demo.log").read_text()
    for stage in ("1/5 record", "published version 1", "unic seed 0 epoch", "5/5 report"):
        assert stage in demo_log
    for log in ("store/ingest.log", "runs/train.log", "results/evaluate.log"):
        assert (out / log).is_file()  # each stage's own log too
    assert "Table II" in Path(out / "report" / "report.md").read_text()


@pytest.mark.parametrize("name", ["store", "unic"])
def test_a_folder_that_shadows_a_stage_is_named(tmp_path, name):
    """Under python -m the current folder comes first on the import path: an empty store/
    there would be imported instead of the installed package."""
    (tmp_path / name).mkdir()
    done = subprocess.run([sys.executable, "-m", "unic_platform", "info", "x"], cwd=tmp_path,
                          capture_output=True, text=True, timeout=60)
    assert_one_line_error(done, 2, str(tmp_path / name), f"installed '{name}' package",
                          "run unic from another folder, or rename it")
    script = Path(sys.executable).with_name("unic")  # the console script is not affected
    assert subprocess.run([str(script), "--version"], cwd=tmp_path).returncode == 0
