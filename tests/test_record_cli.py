"""`unic record` as a user runs it: bad input, refusing to clobber, interruption and resume."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

from mcap.reader import make_reader

from record.annotation import sidecar_path
from tests.conftest import TINY_SEED


def unic(*args: str, timeout: float = 120, cwd: Path | None = None
         ) -> subprocess.CompletedProcess:
    """``python -m unic_platform ARGS`` as a user runs it (one torch thread: tests/conftest.py)."""
    return subprocess.run([sys.executable, "-m", "unic_platform", *args], capture_output=True,
                          text=True, timeout=timeout, cwd=cwd)


def assert_one_line_error(proc: subprocess.CompletedProcess, code: int, *words: str) -> None:
    assert proc.returncode == code, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), proc.stderr
    assert "Traceback" not in proc.stderr
    for w in words:
        assert w in lines[0]


def test_unknown_preset_and_invalid_config_exit_2(tmp_path):
    assert_one_line_error(unic("record", "--preset", "huge", "--out", str(tmp_path / "a")), 2,
                          "huge", "tiny")
    bad = tmp_path / "bad.toml"
    bad.write_text("[camera]\nwidth = 2\n")
    assert_one_line_error(unic("record", "--config", str(bad), "--out", str(tmp_path / "b")), 2,
                          str(bad), "camera", "width")
    bad.write_text("[timing]\nrate = 10\n")
    assert_one_line_error(unic("record", "--config", str(bad), "--out", str(tmp_path / "b")), 2,
                          "timing.rate")
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()


def test_existing_folder_is_refused_unless_overwrite(tmp_path):
    out = tmp_path / "rec"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    assert_one_line_error(unic("record", "--out", str(out)), 2, "--overwrite")
    done = unic("record", "--out", str(out), "--overwrite", "--workers", "1")
    assert done.returncode == 0, done.stderr
    assert (out / "notes.txt").read_text() == "mine"  # only our own files are replaced
    assert_one_line_error(unic("record", "--out", str(out)), 2, "complete", "--overwrite")


def _complete_mcap(path: Path) -> bool:
    with path.open("rb") as fh:
        reader = make_reader(fh)
        return reader.get_summary() is not None and sum(1 for _ in reader.iter_messages()) > 0


def test_interrupted_run_leaves_complete_files_and_resumes(tmp_path, tiny_recording):
    out = tmp_path / "rec"
    proc = subprocess.Popen([sys.executable, "-m", "unic_platform", "record", "--out", str(out),
                             "--seed", str(TINY_SEED), "--workers", "1"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 60
    while len(list(out.glob("*.mcap"))) < 3 and time.time() < deadline:
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    finished = sorted(out.glob("*.mcap"))
    assert 3 <= len(finished) < 15
    assert all(_complete_mcap(p) for p in finished)  # no visible partial files
    resumed = unic("record", "--out", str(out), "--seed", str(TINY_SEED), "--workers", "2")
    assert resumed.returncode == 0, resumed.stderr
    recorded = int(resumed.stdout.split("recorded ")[1].split(" ")[0])
    assert recorded <= 15 - len(finished) + 1
    assert not [p for p in out.iterdir() if p.name.startswith(".tmp-")]
    # Resumed output equals an uninterrupted recording with the same seed, file by file.
    for ref in sorted(tiny_recording.glob("*.mcap")):
        assert (out / ref.name).read_bytes() == ref.read_bytes(), ref.name
        assert sidecar_path(out / ref.name).read_text() == sidecar_path(ref).read_text()
