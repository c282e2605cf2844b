"""One error boundary per recording: whatever one input raises, the others are ingested.

Expected faults (odd stamps, a foreign schema text, values the store cannot hold) fail their
file with one line naming it; an unexpected exception (a bug) is one line too, counted apart
(exit code 3), its traceback in the store's log file only.
"""

from __future__ import annotations

import struct
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pytest

import ingest.pipeline
from ingest import ingest as run_ingest
from ingest import load_ingest_config
from ingest.report import EXIT_UNEXPECTED
from store import open_store
from store.writer import LOG
from tests.test_ingest_faults import _rewrite

CLOUDS = "/camera/depth/points"


def _sec(value: int) -> Callable[[str, int, bytes], bytes]:
    """A payload change: cloud 2's header stamp seconds (the CDR int32 after the 4-byte
    encapsulation header) set to ``value``."""
    return lambda topic, k, data: (data[:4] + struct.pack("<i", value) + data[8:]
                                   if topic == CLOUDS and k == 2 else data)


_PAUSE_S = 220_000_000  # 7 years: a gap of 2.2e9 frames at 10 Hz, past int32


def _paused(topic: str, k: int, data: bytes) -> bytes:
    """A payload change: clouds from 2 on stamped ``_PAUSE_S`` later (their log times too:
    a pause of the recording, not a clock jump)."""
    if topic != CLOUDS or k < 2:
        return data
    return data[:4] + struct.pack("<i", struct.unpack("<i", data[4:8])[0] + _PAUSE_S) + data[8:]


MUTANTS: dict[str, tuple[dict, str]] = {
    "negative-stamp": ({"payload": _sec(-5)}, "header stamp -4800000000 ns, outside 0"),
    "log-time-max": ({"log_time": lambda t, k, v: 2**64 - 1 if k == 1 else v},
                     "log time 18446744073709551615 ns, outside 0"),
    "clock-jump": ({"payload": _sec(2**31 - 1)},
                   "header stamps jump by +380258047.1 s between messages 1 and 2 while the log "
                   "time advances +0.1 s (a clock jump"),
    "long-pause": ({"payload": _paused, "log_time": lambda t, k, v: v + _PAUSE_S * 10**9 if (
        t == CLOUDS and k >= 2) else v}, "dropped_frames = 2200000000 does not fit the store's "
                   "int32 column"),
    "empty-schema": ({"schema_text": {CLOUDS: b""}}, "lack a header stamp"),
    "foreign-schema": ({"schema_text": {"/ft/wrench": b"int32 x\n"}}, "lack a header stamp"),
    "huge-seed": ({"metadata": {"seed": str(10**40)}}, "seed 1" + "0" * 40 + " is outside"),
    "long-object": ({"metadata": {"object": "x" * 5000}}, "object has 5000 characters"),
}


@pytest.mark.parametrize("name", sorted(MUTANTS))
def test_an_odd_recording_fails_alone_before_publication(synthetic_episode, tmp_path: Path,
                                                         name: str):
    data = tmp_path / "data"
    data.mkdir()
    synthetic_episode(data, "good")
    changes, problem = MUTANTS[name]
    src = synthetic_episode(tmp_path, name)
    _rewrite(src, data / f"{name}.mcap", **changes)
    report = run_ingest([data], tmp_path / "store", load_ingest_config(), workers=1)
    assert report.added == ["good"] and report.changed
    assert [f.path for f in report.failed] == [str(data / f"{name}.mcap")]
    failure = report.failed[0]
    assert not failure.unexpected and "\n" not in failure.message
    assert failure.message.startswith(str(data / f"{name}.mcap")) and problem in failure.message
    assert report.exit_code == 1
    assert open_store(tmp_path / "store").episodes["episode_id"].to_list() == ["good"]


def _bug_in(victim: str, monkeypatch: pytest.MonkeyPatch) -> None:
    """Make processing the recording named ``victim`` raise an exception no check expects."""
    real = ingest.pipeline.process_recording

    def buggy(path: str, *args, **kwargs):
        if Path(path).name == victim:
            raise ZeroDivisionError("division by zero\nsecond line")
        return real(path, *args, **kwargs)

    monkeypatch.setattr(ingest.pipeline, "process_recording", buggy)


def test_an_unexpected_exception_is_counted_apart(synthetic_episode, tmp_path: Path,
                                                  monkeypatch: pytest.MonkeyPatch):
    data = tmp_path / "data"
    data.mkdir()
    for name in ("a", "b", "c"):
        synthetic_episode(data, name)
    _bug_in("b.mcap", monkeypatch)
    report = run_ingest([data], tmp_path / "store", load_ingest_config(), workers=1)
    assert report.added == ["a", "c"]
    [bug] = report.unexpected
    assert bug.path == str(data / "b.mcap") and bug.message.startswith(f"{data / 'b.mcap'}: ")
    assert "ZeroDivisionError (division by zero second line)" in bug.message
    assert "\n" not in bug.message and report.exit_code == EXIT_UNEXPECTED
    assert ("of which unexpected (bugs)", "1") in report.summary_rows()


_BUGGY_CLI = """
import sys
from pathlib import Path
import ingest.pipeline as pipeline
real = pipeline.process_recording
def buggy(path, *args, **kwargs):
    if Path(path).name == "bad.mcap":
        raise ZeroDivisionError("division by zero")
    return real(path, *args, **kwargs)
pipeline.process_recording = buggy
from unic_platform.cli import main
main(sys.argv[1:])
"""


def test_the_cli_logs_a_bug_s_traceback_to_the_file_only(synthetic_episode, tmp_path: Path):
    data = tmp_path / "data"
    data.mkdir()
    synthetic_episode(data, "good")
    synthetic_episode(data, "bad")
    store = tmp_path / "store"
    args = ["ingest", str(data), "--store", str(store), "--workers", "1"]
    done = subprocess.run([sys.executable, "-c", _BUGGY_CLI, *args], capture_output=True,
                          text=True, timeout=120)
    assert done.returncode == EXIT_UNEXPECTED, done.stderr
    assert "Traceback" not in done.stderr + done.stdout
    assert f"error: {data / 'bad.mcap'}: unexpected ZeroDivisionError" in done.stderr
    text = (store / LOG).read_text()
    assert "Traceback" in text and "in buggy\nZeroDivisionError: division by zero" in text
    assert open_store(store).episodes["episode_id"].to_list() == ["good"]
    verbose = subprocess.run([sys.executable, "-c", _BUGGY_CLI, "--verbose", *args],
                             capture_output=True, text=True, timeout=120)
    assert "Traceback" in verbose.stderr  # --verbose shows it on the console too


def _overlapping(role, k, msg):
    if role == "points":  # x declared float64 where float32 x and y lie
        msg["fields"] = [dict(f, datatype=8) if f["name"] == "x" else f for f in msg["fields"]]
    return msg


def _nanosec(role, k, msg):
    if role == "wrench" and k == 1:
        msg["header"]["stamp"]["nanosec"] = 4_000_000_000
    return msg


def _clock(role, k, msg):
    if role == "wrench":  # the F/T clock 100 s ahead of the camera's
        msg["header"]["stamp"]["sec"] += 100
    return msg


def _jump_back(role, k, msg):
    if role == "points" and k >= 2:  # the camera's clock stepped back a day (NTP)
        msg["header"]["stamp"]["sec"] -= 86_400
    return msg


@pytest.mark.parametrize(("mutate", "problem"), [
    (_overlapping, "point cloud 0: PointCloud2 fields 'x' and 'y' overlap"),
    (_nanosec, "/ft/wrench: message 1 has header stamp nanosec 4000000000, outside 0"),
    (_clock, "/ft/wrench (wrench): no sample within 50 ms of any cloud stamp"),
    (_jump_back, "/camera/depth/points: header stamps jump by -86399.9 s between messages 1 "
                 "and 2 while the log time advances +0.1 s (a clock jump"),
])
def test_lies_the_fuzzer_found_are_rejected(synthetic_episode, tmp_path: Path, mutate,
                                            problem: str):
    data = tmp_path / "data"
    data.mkdir()
    synthetic_episode(data, "good")
    bad = synthetic_episode(data, "odd", mutate=mutate)
    report = run_ingest([data], tmp_path / "store", load_ingest_config(), workers=1)
    assert report.added == ["good"] and len(report.failed) == 1, report.failed
    assert report.failed[0].message.startswith(f"{bad}: {problem}"), report.failed
