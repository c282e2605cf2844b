"""Experiment configs shipped with the platform, as TOML files grouped by stage.

``configs/record/*.toml`` are rig presets, ``configs/train/*.toml`` training protocols,
``configs/ingest/*.toml`` topic mappings and preprocessing. A preset only overrides the code
defaults of its config dataclass; it never executes code.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, TypeVar

from store.config import load_toml, merge
from store.errors import ConfigError

__all__ = ["CONFIG_DIR", "load_layered", "preset_names", "preset_path"]

T = TypeVar("T")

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


def load_layered(defaults: T, group: str, preset: str | None = None,
                 path: str | Path | None = None, overrides: dict[str, Any] | None = None) -> T:
    """``defaults``, then preset ``configs/<group>/<preset>.toml``, then the user TOML file
    ``path``, then ``overrides`` (a nested mapping); each layer re-validated."""
    cfg = defaults
    if preset:
        source = preset_path(group, preset)
        cfg = merge(cfg, load_toml(source), str(source))
    if path:
        cfg = merge(cfg, load_toml(path), str(path))
    if overrides:
        cfg = merge(cfg, overrides, "command line")
    return cfg
