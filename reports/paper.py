"""The paper's own numbers (Tables I to V), transcribed from its LaTeX source.

Source: Xu and Shirai, "UNIC: Learning Unified Multimodal Extrinsic Contact Estimation"
(``shared/seed/000_4580e812afb1d17c.txt``). Real-robot data (MELFA arm, GelSight Minis,
RealSense D435), timings on one RTX 3080. ``None`` is the paper's "-" (a cell that does not
apply); a method the paper leaves out of a table (E2E in Table IV) has no entry at all.
``tests/test_report_paper.py`` checks every cell against the paper text.
"""

from __future__ import annotations

from store.schema import CONDITIONS

__all__ = [
    "PAPER_DATASET",
    "PAPER_METRICS",
    "PAPER_SOURCE",
    "PAPER_TIMING_DEVICE",
    "PAPER_TIMING_MS",
    "paper_value",
]

PAPER_SOURCE = "real-robot data, timings on an RTX 3080 GPU; not directly comparable to ours"

PAPER_DATASET: dict[str, dict[str, tuple[int, int]]] = {
    # Table I: (episodes, frames) per object set and group.
    "seen": {"all": (1500, 32274), "train": (1200, 25751), "valid": (300, 6523),
             "all_contact": (272, 4476), "single_contact": (131, 1810),
             "no_contact": (28, 2047)},
    "unseen": {"all": (150, 4555), "train": (0, 0), "valid": (150, 4555),
               "all_contact": (120, 3250), "single_contact": (60, 1574),
               "no_contact": (30, 1305)},
}

_Row = tuple[float | None, ...]

# Tables II to IV, as printed: per method and object set, the five conditions in
# store.schema.CONDITIONS order (All, Rotation, Tac, FT, FT & Tac).
PAPER_METRICS: dict[str, dict[str, dict[str, _Row]]] = {
    "chamfer_mm": {  # Table II
        "unic": {"seen": (9.6, 9.4, 9.7, 9.7, 9.8), "unseen": (33.4, 32.5, 33.5, 33.5, 32.9)},
        "unic_nomask": {"seen": (7.9, 15.5, 199.2, 15.1, 210.2),
                        "unseen": (33.4, 28.4, 215.4, 27.9, 230.3)},
        "e2e": {"seen": (32.8, 33.3, 36.9, 31.8, 34.9), "unseen": (45.3, 45.1, 47.0, 44.6, 45.2)},
        "visual": {"seen": (17.9, 18.0, None, None, None),
                   "unseen": (54.0, 55.4, None, None, None)},
    },
    "point_mm": {  # Table III
        "unic": {"seen": (16.7, 15.4, 16.2, 15.5, 16.8),
                 "unseen": (23.4, 23.0, 25.3, 23.8, 25.1)},
        "unic_nomask": {"seen": (14.8, 18.8, 118.4, 18.2, 128.0),
                        "unseen": (26.4, 27.8, 125.7, 28.6, 132.4)},
        "e2e": {"seen": (16.1, 16.4, 23.1, 16.6, 23.0), "unseen": (25.3, 24.6, 26.7, 24.7, 27.2)},
        "visual": {"seen": (22.2, 22.2, None, None, None),
                   "unseen": (40.0, 41.0, None, None, None)},
    },
    "noncontact_mae": {  # Table IV (E2E omitted by the paper)
        "unic": {"seen": (0.024, 0.050, 0.022, 0.088, 0.092),
                 "unseen": (0.018, 0.012, 0.014, 0.058, 0.076)},
        "unic_nomask": {"seen": (0.006, 0.081, 0.092, 0.106, 0.104),
                        "unseen": (0.004, 0.046, 0.086, 0.088, 0.098)},
        "visual": {"seen": (0.054, 0.054, None, None, None),
                   "unseen": (0.051, 0.048, None, None, None)},
    },
}

# Table V, UNIC only; the paper prints seconds (0.0015 s), stored here in ms.
PAPER_TIMING_MS: dict[str, _Row] = {"unic": (1.5, 1.5, 1.1, 1.5, 1.0)}
PAPER_TIMING_DEVICE = "RTX 3080"

_CONDITION_INDEX = {c.name: i for i, c in enumerate(CONDITIONS)}


def paper_value(metric: str, method: str, objects: str, condition: str) -> float | None:
    """The paper's number for one cell of Tables II to IV; ``None`` where it has none."""
    row = PAPER_METRICS.get(metric, {}).get(method, {}).get(objects)
    return None if row is None else row[_CONDITION_INDEX[condition]]
