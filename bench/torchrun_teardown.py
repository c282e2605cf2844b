"""Why ``unic.train.train_runs`` ends with a barrier: a gloo rank that leaves early can abort.

    python -m bench.torchrun_teardown --runs 40             # rank 1 leaves while rank 0 works
    python -m bench.torchrun_teardown --runs 40 --barrier   # every rank waits, as train_runs does
    python -m bench.torchrun_teardown --runs 40 --json teardown.json

Each run is one ``torchrun --standalone --nproc-per-node 2`` job of this module's worker: a gloo
process group, a small ``DistributedDataParallel`` model trained three steps, then rank 0 stays
busy for a seeded random lag (0 to ``--lag`` s, as rank 0 writes the summaries after the last
epoch) while rank 1 destroys its group and exits. It prints how many jobs failed and how many
of them a rank ended with ``terminate called without an active exception`` (a C++ abort at
interpreter exit), with the machine. The abort is rare on an idle machine: run it beside
another job (``--runs`` on two shells at once, or beside ``make test``) to see it. Not a test:
tests/test_train.py runs ``unic train`` under torchrun.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from bench.common import machine, run_main, write_figures

ABORT = "terminate called without an active exception"


def worker(lag: float, barrier: bool) -> None:
    """One rank of a job: train a few DDP steps, rank 0 lags ``lag`` s, then tear down."""
    import torch
    import torch.distributed as dist

    dist.init_process_group("gloo")
    model = torch.nn.parallel.DistributedDataParallel(torch.nn.Linear(4, 2))
    for _ in range(3):
        model(torch.randn(3, 4)).sum().backward()
    dist.barrier()
    if dist.get_rank() == 0:
        time.sleep(lag)  # rank 0 still at work, as when it writes a run's summary
    if barrier:
        dist.barrier()
    del model
    dist.destroy_process_group()


def job(lag: float, barrier: bool) -> tuple[bool, bool]:
    """One torchrun job of two workers: (it failed, a rank aborted)."""
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc-per-node",
           "2", "-m", "bench.torchrun_teardown", "--worker", "--lag", str(lag)]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    done = subprocess.run(cmd + (["--barrier"] if barrier else []), capture_output=True,
                          text=True, timeout=300, env=env)
    return done.returncode != 0, ABORT in done.stderr


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs", type=int, default=40, help="torchrun jobs")
    parser.add_argument("--lag", type=float, default=0.9,
                        help="rank 0's largest lag, s (each job draws one from 0 to it)")
    parser.add_argument("--barrier", action="store_true",
                        help="every rank waits at a barrier before tearing down")
    parser.add_argument("--seed", type=int, default=0, help="seed of the lags")
    parser.add_argument("--json", type=Path, help="also write the counts here")
    parser.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker:
        worker(args.lag, args.barrier)
        return
    print(machine())
    lags = np.random.default_rng(args.seed).uniform(0.0, args.lag, args.runs)
    tic, failed, aborted = time.perf_counter(), 0, 0
    for lag in lags:
        fail, abort = job(float(lag), args.barrier)
        failed, aborted = failed + fail, aborted + abort
    seconds = time.perf_counter() - tic
    print(f"{args.runs} jobs, {'with' if args.barrier else 'without'} the final barrier, "
          f"lags 0-{args.lag} s (seed {args.seed}): {failed} failed, {aborted} with a rank "
          f"that aborted ({seconds:.0f} s)")
    if args.json:
        write_figures(args.json, args, failed=failed, aborted=aborted, seconds=round(seconds, 1))


if __name__ == "__main__":
    run_main(main)
