"""The platform's one exception hierarchy.

Every expected fault (bad config, bad input file, bad checkpoint) raises a subclass of
:class:`UnicError` whose message is one line naming the file or key and the problem. The CLI
prints that line and exits with :attr:`UnicError.exit_code`; nothing else is caught.
"""

from __future__ import annotations

__all__ = ["CheckpointError", "ConfigError", "DataError", "UnicError"]


class UnicError(Exception):
    """Base class of all expected platform errors."""

    exit_code = 1


class ConfigError(UnicError):
    """An invalid option, preset or config file: a usage error (exit code 2)."""

    exit_code = 2


class DataError(UnicError):
    """A recording, annotation or store that cannot be read as the contract says."""


class CheckpointError(UnicError):
    """A checkpoint that is missing, truncated or built from another configuration."""
