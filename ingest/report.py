"""What an ingest run did: added, replaced, unchanged and failed recordings, and a summary."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

__all__ = ["EXIT_FAILED", "EXIT_UNEXPECTED", "Failure", "IngestReport", "Unexpected"]

EXIT_FAILED = 1
"""Exit code of ``unic ingest`` when an input could not be ingested (a bad file)."""
EXIT_UNEXPECTED = 3
"""Exit code when an exception no check expected was met (a bug, never filed as a bad input),
whatever else failed."""


@dataclass(frozen=True)
class Failure:
    """A file-level fault: the file and the one-line message (which names the file too).

    ``unexpected`` marks an exception no check expected (a bug in the platform, not a bad
    input); its traceback is in the run's log file (and on the console under ``--verbose``).
    """

    path: str
    message: str
    unexpected: bool = False


@dataclass(frozen=True)
class Unexpected:
    """An exception no check expected, met while processing one input (picklable, so that a
    pool worker can hand it back): the one-line message naming the file, and the traceback."""

    message: str
    traceback: str


@dataclass
class IngestReport:
    """Outcome of :func:`ingest.ingest`. ``ok`` is False when any input failed (the CLI then
    exits non-zero); ``changed`` says whether a new store version was published."""

    store: Path
    version: int | None
    changed: bool
    recordings: int
    added: list[str] = field(default_factory=list)
    replaced: list[str] = field(default_factory=list)
    unchanged: list[str] = field(default_factory=list)
    failed: list[Failure] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)  # input files no log format takes
    warnings: list[str] = field(default_factory=list)  # one-line notes (a stream's rate)
    frames_added: int = 0
    episodes: dict[str, int] = field(default_factory=dict)  # per split, whole store
    frames: dict[str, int] = field(default_factory=dict)  # per split, whole store
    seconds: float = 0.0

    @property
    def ok(self) -> bool:
        return not self.failed

    @property
    def unexpected(self) -> list[Failure]:
        """The failures that were bugs (unexpected exceptions), not bad inputs."""
        return [f for f in self.failed if f.unexpected]

    @property
    def exit_code(self) -> int:
        """0 when every input was ingested, :data:`EXIT_UNEXPECTED` when a bug was met,
        else :data:`EXIT_FAILED`."""
        if self.unexpected:
            return EXIT_UNEXPECTED
        return EXIT_FAILED if self.failed else 0

    @property
    def message(self) -> str:
        """One line on what happened to the store."""
        if self.changed:
            return (f"{self.store}: published version {self.version} (+{len(self.added)} "
                    f"episodes, {len(self.replaced)} replaced, {self.frames_added} frames)")
        if self.version is None:
            return f"{self.store}: nothing ingested, no store written"
        if not self.failed:
            return (f"{self.store}: unchanged at version {self.version} (every input already "
                    "ingested with the same content and config)")
        rest = ("the others already ingested with the same content and config"
                if self.unchanged else "nothing else to ingest")
        return (f"{self.store}: unchanged at version {self.version} ({len(self.failed)} "
                f"{'input' if len(self.failed) == 1 else 'inputs'} failed; {rest})")

    def summary_rows(self) -> list[tuple[str, str]]:
        """(label, value) rows of the end-of-run summary."""
        rate = self.frames_added / self.seconds if self.seconds > 0 else 0.0
        rows = [("store", str(self.store)), ("version", str(self.version)),
                ("recordings found", str(self.recordings)),
                ("added", str(len(self.added))), ("replaced", str(len(self.replaced))),
                ("unchanged", str(len(self.unchanged))), ("failed", str(len(self.failed))),
                ("of which unexpected (bugs)", str(len(self.unexpected))),
                ("skipped (not a log)", str(len(self.skipped))),
                ("frames added", f"{self.frames_added} ({rate:.0f} frames/s)"),
                ("seconds", f"{self.seconds:.1f}")]
        rows += [(f"{split} episodes / frames",
                  f"{self.episodes.get(split, 0)} / {self.frames.get(split, 0)}")
                 for split in sorted(self.episodes)]
        return rows

    def summary_table(self) -> Any:
        """The summary as a ``rich.table.Table``, failures listed below it."""
        from rich.table import Table

        table = Table(title="ingest", show_header=False)
        table.add_column("what", style="bold")
        table.add_column("value")
        for label, value in self.summary_rows():
            table.add_row(label, value)
        for f in self.failed:
            table.add_row("[red]bug[/red]" if f.unexpected else "[red]failed[/red]", f.message)
        for w in self.warnings:
            table.add_row("[yellow]warning[/yellow]", w)
        for p in self.skipped:
            table.add_row("[dim]skipped[/dim]", f"{p}: not a log of any format")
        return table
