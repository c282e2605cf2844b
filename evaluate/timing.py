"""Inference timing per test-time condition (the paper's Table V), on whatever device is here.

Each condition is timed through the inference API a robot program calls
(:class:`unic.infer.ContactEstimator`, its default backend), batch 1 and 1,024 points already
sampled (the model's time, as Table V), as the mean of ``passes`` forward passes after
warm-up; the device is recorded by name, with the threads a frame ran on
(:attr:`~unic.infer.ContactEstimator.frame_threads`).
"""

from __future__ import annotations

import time

import numpy as np
import polars as pl
import torch

from store.provenance import cpu_model
from unic.infer import ContactEstimator
from unic.validate import conditions_for

__all__ = ["TIMING_SCHEMA", "device_name", "time_conditions"]

TIMING_SCHEMA = {"method": pl.String, "condition": pl.String, "device": pl.String,
                 "threads": pl.Int64, "points": pl.Int64, "passes": pl.Int64,
                 "mean_ms": pl.Float64, "std_ms": pl.Float64}
WARMUP = 10


def device_name(device: torch.device) -> str:
    """A readable name: the GPU model, or ``CPU <model>`` (threads are a column of their own)."""
    if device.type == "cuda":
        return torch.cuda.get_device_name(device)
    return f"CPU {cpu_model()}"


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def time_conditions(estimator: ContactEstimator, frame: dict[str, np.ndarray], method: str,
                    passes: int = 100) -> pl.DataFrame:
    """Mean and spread (ms) of ``passes`` forward passes of one ``frame`` per condition.

    ``frame`` maps modality names to single-frame arrays (``points`` (M, 3), ...); those the
    model uses are given to it.
    """
    device, name = estimator.device, device_name(estimator.device)
    inputs = {m: frame[m] for m in estimator.modalities}
    rows = []
    for cond in conditions_for(estimator.model):
        missing = tuple(cond.removed)
        for _ in range(WARMUP):  # builds the fast path for this set of missing modalities
            estimator.predict(**inputs, missing=missing, sampled=True)
        times = []
        for _ in range(passes):
            _sync(device)
            start = time.perf_counter()
            estimator.predict(**inputs, missing=missing, sampled=True)
            _sync(device)
            times.append(time.perf_counter() - start)
        ms = np.array(times) * 1e3
        rows.append((method, cond.name, name, estimator.frame_threads,
                     len(frame["points"]), passes, float(ms.mean()), float(ms.std())))
    return pl.DataFrame(rows, schema=TIMING_SCHEMA, orient="row")
