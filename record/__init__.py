"""Recording: the MCAP recording contract, the episode writer and the simulated rig."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from record.sim.config import RigConfig

__all__ = ["load_rig_config"]


def load_rig_config(preset: str | None = "paper", path: str | Path | None = None,
                    overrides: dict[str, Any] | None = None) -> RigConfig:
    """Rig config from code defaults, then a preset, then a user TOML file, then overrides."""
    from configs import load_layered
    from record.sim.config import RigConfig

    return load_layered(RigConfig(), "record", preset, path, overrides)
