"""What every benchmark prints about the machine it ran on."""

from __future__ import annotations

import os
import platform

from store.provenance import cpu_model


def machine() -> str:
    """One line: CPU model, cores, memory, Python and OS."""
    cpu = cpu_model()
    try:
        mem = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2**30
    except (ValueError, OSError):
        mem = float("nan")
    return (f"{cpu}; {os.cpu_count()} cores; {mem:.0f} GiB; Python {platform.python_version()}; "
            f"{platform.system()} {platform.release()}")
