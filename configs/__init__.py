"""Experiment configs shipped with the platform, as TOML files grouped by stage.

``configs/record/*.toml`` are rig presets, ``configs/train/*.toml`` training protocols,
``configs/ingest/*.toml`` topic mappings and preprocessing. A preset only overrides the code
defaults of its config dataclass; it never executes code.
"""

from __future__ import annotations

from pathlib import Path

from store.errors import ConfigError

__all__ = ["CONFIG_DIR", "preset_names", "preset_path"]

CONFIG_DIR = Path(__file__).resolve().parent


def preset_names(group: str) -> list[str]:
    """Names of the presets of ``group`` (``record``, ``train``, ``ingest``)."""
    return sorted(p.stem for p in (CONFIG_DIR / group).glob("*.toml"))


def preset_path(group: str, name: str) -> Path:
    """Path of preset ``name`` of ``group``; an unknown name is a :class:`ConfigError`."""
    path = CONFIG_DIR / group / f"{name}.toml"
    if not path.is_file():
        raise ConfigError(
            f"unknown {group} preset {name!r} (available: {', '.join(preset_names(group))})")
    return path
