"""Recording: the MCAP recording contract, the episode writer and the simulated rig."""

from __future__ import annotations

from pathlib import Path
from typing import Any

__all__ = ["load_rig_config"]


def load_rig_config(preset: str | None = "paper", path: str | Path | None = None,
                    overrides: dict[str, Any] | None = None):
    """Rig config from code defaults, then a preset, then a user TOML file, then overrides."""
    from configs import preset_path
    from record.sim.config import RigConfig
    from store.config import load_toml, merge

    cfg = RigConfig()
    if preset:
        source = preset_path("record", preset)
        cfg = merge(cfg, load_toml(source), str(source))
    if path:
        cfg = merge(cfg, load_toml(path), str(path))
    if overrides:
        cfg = merge(cfg, overrides, "command line")
    return cfg
