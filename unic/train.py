"""Training: one loop for UNIC and its three baselines, several seeds, exact resume, DDP.

``train_runs`` loads the store's train and val splits once (tensors over the Arrow buffers,
labels computed once), then trains every (method, seed) into its own run folder::

    OUT/<method>/seed<k>/
      config.json              resolved config, method, seed, store path and version, provenance
                               (of every process that trained it, when resumed)
      checkpoint.safetensors   model + optimiser state, JSON header (config, epoch, step)
      log.parquet              validation metrics: epoch, step, objects, subset, condition,
                               metric, value, n_frames, split (val: the validation split, every
                               condition; train: a fixed sample of training frames, all
                               modalities; tidy, appended per validation)
      loss.parquet             per epoch: epoch, step, loss, lr, seconds, frames_per_s
      summary.parquet          mean of the last K validations (objects, subset, condition,
                               metric, value, n_frames, validations)

Every random choice derives from (seed, epoch): the model initialisation from the seed, each
epoch's shuffle from (seed, epoch) (the same on every rank), its masking and augmentation from
(seed, epoch, rank). A checkpoint is written after every epoch,
so ``resume`` continues from the last completed epoch and reproduces the uninterrupted run.

Distributed: launched by ``torchrun`` (``WORLD_SIZE``/``RANK`` in the environment), every
process trains on its share of each batch through ``DistributedDataParallel`` (gloo on CPU,
nccl on CUDA); only rank 0 validates and writes. Entry point: ``unic train`` (under torchrun:
``torchrun --nproc-per-node N -m unic_platform train ...``).
"""

from __future__ import annotations

import io
import json
import logging
import math
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl
import torch
import torch.distributed as dist
from torch import Tensor

from store.atomic import write_json_atomic, write_parquet_atomic
from store.config import config_diff, to_dict
from store.contract import MAX_SEED
from store.errors import CheckpointError, ConfigError
from store.preprocess import Preprocess
from store.provenance import provenance
from store.reader import same_version, version_entry
from unic.checkpoint import (
    CHECKPOINT,
    Checkpoint,
    load_state,
    read_checkpoint,
    write_checkpoint,
)
from unic.config import TrainConfig, resolve, shadowed
from unic.data import Batch, FrameSet, augment, load_frames
from unic.device import resolve_device
from unic.model import UNIC
from unic.validate import evaluate_grid, grid_table, load_validation

__all__ = ["EpochEvent", "Progress", "RunResult", "make_optimizer", "run_dir", "train_runs",
           "train_step"]

Progress = Callable[[int, int, str], None]
"""``progress(steps done, steps in all runs, what is training)``."""

EXECUTION_KEYS = ("device", "threads", "val_batch_size")  # may change when a run resumes
DEBUG_STEPS = 3  # steps per epoch in a debug run
DEBUG_VAL_FRAMES = 64  # validation frames per object set in a debug run

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class RunResult:
    """A finished run: its folder, per-epoch mean training loss, and the mean of the last K
    validations (tidy: objects, subset, condition, metric, value, n_frames, validations)."""

    method: str
    seed: int
    run_dir: Path
    losses: list[float]
    summary: pl.DataFrame


@dataclass(frozen=True)
class EpochEvent:
    """Passed to ``on_epoch`` after an epoch's checkpoint is written (rank 0 only)."""

    method: str
    seed: int
    epoch: int
    step: int
    loss: float
    validation: pl.DataFrame | None


def run_dir(out: str | Path, method: str, seed: int) -> Path:
    """The run folder of ``method`` and ``seed`` under ``out``."""
    return Path(out) / method / f"seed{seed}"


# ----------------------------------------------------------------------------- setup


@dataclass(frozen=True)
class _Dist:
    """This process's place in a torchrun job (world 1 without torchrun)."""

    rank: int = 0
    world: int = 1
    local_rank: int = 0

    @property
    def main(self) -> bool:
        return self.rank == 0

    @classmethod
    def from_env(cls, device: torch.device) -> _Dist:
        world = int(os.environ.get("WORLD_SIZE", "1"))
        if world == 1:
            return cls()
        if not dist.is_initialized():
            dist.init_process_group("nccl" if device.type == "cuda" else "gloo")
        return cls(dist.get_rank(), world, int(os.environ.get("LOCAL_RANK", "0")))

    def barrier(self) -> None:
        if self.world > 1:
            dist.barrier()


def _generator(device: torch.device, *key: int) -> torch.Generator:
    """A generator seeded from ``key`` (e.g. seed, epoch, purpose, rank) alone."""
    seed = int(np.random.SeedSequence(list(key)).generate_state(1, np.uint64)[0])
    return torch.Generator(device).manual_seed(seed)


def make_optimizer(model: UNIC, cfg: TrainConfig) -> torch.optim.AdamW:
    """AdamW; weight decay on matrices and embeddings (dim >= 2), not on biases and norms."""
    params = [p for p in model.parameters() if p.requires_grad]
    groups = [{"params": [p for p in params if p.dim() >= 2], "weight_decay": cfg.weight_decay},
              {"params": [p for p in params if p.dim() < 2], "weight_decay": 0.0}]
    return torch.optim.AdamW(groups, lr=cfg.lr, betas=cfg.betas)


def _lr(cfg: TrainConfig, step: int, total: int, per_epoch: int) -> float:
    """Linear warm-up, then cosine decay from ``lr`` towards ``min_lr`` (reached one step
    after the last)."""
    warmup = round(cfg.warmup_epochs * per_epoch)
    if step < warmup:
        return cfg.lr * (step + 1) / warmup
    progress = (step - warmup) / max(total - warmup, 1)
    return cfg.min_lr + 0.5 * (cfg.lr - cfg.min_lr) * (1 + math.cos(math.pi * min(progress, 1)))


def train_step(model: UNIC, batch: Batch, cfg: TrainConfig, optimizer: torch.optim.Optimizer,
               masking: torch.Generator, moving: torch.Generator,
               forward: torch.nn.Module | None = None) -> Tensor:
    """One optimisation step on ``batch`` (as ``FrameSet.batch`` gives it, changed in place):
    augmentation, forward pass through ``forward`` (the model, or its DDP wrapper), the head's
    loss (plus the TCP readout's, with ``model.tcp_aux``), backward, gradient clipping,
    optimiser step. Returns the detached loss. The training loop and ``bench.model_latency``
    both time this one step."""
    augment(batch, model.head, cfg.augment, moving)
    out, g = (forward or model)(batch.inputs, batch.present, generator=masking,
                                with_global=True)
    loss = model.head.loss(out, batch.labels, batch.targets, cfg, model.norm["points"])
    if model.tcp_readout is not None:
        loss = loss + model.cfg.tcp_aux * model.tcp_loss(g, batch.targets["tcp"],
                                                         batch.targets["has_tcp"])
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    if cfg.grad_clip > 0:
        torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip)
    optimizer.step()
    return loss.detach()


# ----------------------------------------------------------------------------- the loop


def _fit(model: UNIC, data: FrameSet, evals: _EvalSets, cfg: TrainConfig, method: str,
         seed: int, folder: Path, meta: dict[str, Any], start_epoch: int,
         optimizer: torch.optim.Optimizer, world: _Dist, device: torch.device,
         bar: Callable[[int, str | None], None],
         on_epoch: Callable[[EpochEvent], None] | None) -> None:
    """Train from ``start_epoch`` to ``cfg.epochs``; checkpoint and (when due) validate."""
    ddp = (torch.nn.parallel.DistributedDataParallel(model, device_ids=[device] if
                                                     device.type == "cuda" else None)
           if world.world > 1 else model)
    per_epoch = _steps(cfg, len(data))
    total = cfg.epochs * per_epoch
    for epoch in range(start_epoch, cfg.epochs):
        model.train()
        order = torch.randperm(len(data), generator=_generator(torch.device("cpu"), seed, epoch, 0))
        masking = _generator(device, seed, epoch, 1, world.rank)
        moving = _generator(device, seed, epoch, 2, world.rank)
        tic, loss_sum = time.perf_counter(), torch.zeros((), device=device)
        for i in range(per_epoch):
            step = epoch * per_epoch + i
            lr = _lr(cfg, step, total, per_epoch)
            for group in optimizer.param_groups:
                group["lr"] = lr
            index = order[i * cfg.batch_size:(i + 1) * cfg.batch_size][world.rank::world.world]
            batch = data.batch(index, device, model.cfg.modalities)
            loss_sum += train_step(model, batch, cfg, optimizer, masking, moving, forward=ddp)
            bar(1, None)
        if world.world > 1:
            dist.all_reduce(loss_sum)
        seconds = time.perf_counter() - tic
        mean_loss = loss_sum.item() / (per_epoch * world.world)
        bar(0, f"{method} seed {seed} epoch {epoch + 1}/{cfg.epochs} loss {mean_loss:.4f}")
        step = (epoch + 1) * per_epoch
        validation = None
        if world.main:
            frames = min(len(data), per_epoch * cfg.batch_size)
            _append(folder / "loss.parquet", pl.DataFrame(
                {"epoch": [epoch + 1], "step": [step], "loss": [mean_loss], "lr": [lr],
                 "seconds": [seconds], "frames_per_s": [frames / seconds]}))
            if (epoch + 1) % cfg.val_every == 0 or epoch + 1 == cfg.epochs:
                validation = evaluate_grid(model, evals.val, batch_size=cfg.val_batch_size)
                rows = [validation.with_columns(pl.lit("val").alias("split"))]
                if len(evals.train):
                    rows.append(evaluate_grid(model, evals.train, ["all"],
                                              batch_size=cfg.val_batch_size)
                                .with_columns(pl.lit("train").alias("split")))
                _append(folder / "log.parquet", pl.concat(rows).select(
                    pl.lit(epoch + 1).alias("epoch"), pl.lit(step).alias("step"), pl.all()))
            write_checkpoint(folder / CHECKPOINT, model, {**meta, "epoch": epoch + 1,
                                                          "step": step}, optimizer)
        world.barrier()
        if world.main and on_epoch is not None:
            on_epoch(EpochEvent(method, seed, epoch + 1, step, mean_loss, validation))


def _append(path: Path, rows: pl.DataFrame) -> None:
    """Append ``rows`` to the Parquet file ``path`` (rewritten atomically)."""
    table = pl.concat([pl.read_parquet(path), rows], how="diagonal_relaxed") \
        if path.is_file() else rows
    write_parquet_atomic(path, table)


def _truncate(path: Path, epoch: int) -> None:
    """Drop rows logged after ``epoch`` (an interrupted run that did not checkpoint them)."""
    if path.is_file():
        write_parquet_atomic(path, pl.read_parquet(path).filter(pl.col("epoch") <= epoch))


# ----------------------------------------------------------------------------- one run


@dataclass(frozen=True)
class _EvalSets:
    """What every validation scores: the validation split and a fixed sample of the training
    frames (the learning curves' train side)."""

    val: FrameSet
    train: FrameSet


def _summary(folder: Path, k: int) -> pl.DataFrame:
    """Mean of the last ``k`` validations in ``folder``'s log (its validation-split rows)."""
    log = pl.read_parquet(folder / "log.parquet")
    if "split" in log.columns:  # logs written before the learning curves have none
        log = log.filter(pl.col("split") == "val")
    last = log["epoch"].unique().sort().tail(k)
    keys = ["objects", "subset", "condition", "metric"]
    return (log.filter(pl.col("epoch").is_in(last.implode()))
            .with_columns(pl.col("value").fill_nan(None))
            .group_by(keys, maintain_order=True)
            .agg(pl.col("value").mean(), pl.col("n_frames").max(),
                 pl.len().alias("validations")))


def _train_one(store_path: Path, store: Any, data: FrameSet, evals: _EvalSets, method: str,
               seed: int, out: Path, config: TrainConfig, world: _Dist,
               device: torch.device, bar: Callable[[int, str | None], None],
               on_epoch: Callable[[EpochEvent], None] | None,
               ckpt: Checkpoint | None) -> RunResult:
    """Train one run, or resume it from ``ckpt`` (its checkpoint, as :func:`_check_runs`
    checked it); its result."""
    cfg = resolve(config, method)
    folder = run_dir(out, method, seed)
    resolved = _resolved(config, method, seed)
    meta = {**resolved, "shapes": {k: list(v) for k, v in store.shapes.items()},
            "store": version_entry(store),
            "preprocess": to_dict(Preprocess.from_meta(store.meta, f"{store_path} dataset.json"))}
    torch.manual_seed(seed)
    model = UNIC(cfg.model, store.shapes)
    model.set_normalization(store.normalization)
    model.to(device)
    optimizer = make_optimizer(model, cfg)
    start = 0
    if ckpt is not None:
        start, before = _restore(ckpt, model, optimizer, device)
        meta["store"] = _resumed_store(folder, before.get("store"), meta["store"])
    if world.main and start >= cfg.epochs:  # finished: keep the record of what trained it
        log.info("%s seed %d: finished (%d epochs) in %s", method, seed, cfg.epochs, folder)
    elif world.main:
        log.info("%s seed %d: epochs %d-%d, %d steps each, into %s", method, seed, start + 1,
                 cfg.epochs, _steps(cfg, len(data)), folder)
        folder.mkdir(parents=True, exist_ok=True)
        _truncate(folder / "log.parquet", start)
        _truncate(folder / "loss.parquet", start)
        write_json_atomic(folder / "config.json",
                          {**meta, **_provenance(folder, resumed=start > 0)})
    bar(start * _steps(cfg, len(data)), f"{method} seed {seed}")
    _fit(model, data, evals, cfg, method, seed, folder, meta, start, optimizer, world, device,
         bar, on_epoch)
    losses = pl.read_parquet(folder / "loss.parquet")["loss"].to_list() if world.main else []
    summary = _summary(folder, cfg.val_last_k) if world.main else pl.DataFrame()
    if world.main:
        write_parquet_atomic(folder / "summary.parquet", summary)
    return RunResult(method, seed, folder, losses, summary)


def _provenance(folder: Path, resumed: bool) -> dict[str, Any]:
    """This process's ``provenance``; a resumed run also keeps, in ``provenance_earlier``
    (oldest first), those of the processes that trained its earlier epochs."""
    now: dict[str, Any] = {"provenance": provenance()}
    if not resumed:
        return now
    try:
        before = json.loads((folder / "config.json").read_text())
    except (OSError, ValueError) as exc:
        log.warning("%s: earlier provenance unreadable (%s); only this process's is kept",
                    folder / "config.json", exc)
        return now
    earlier = [*before.get("provenance_earlier", []), before.get("provenance")]
    return {**now, "provenance_earlier": [p for p in earlier if p]}


def _steps(cfg: TrainConfig, frames: int) -> int:
    per_epoch = max(1, frames // cfg.batch_size)
    return min(per_epoch, DEBUG_STEPS) if cfg.debug else per_epoch


def _resolved(config: TrainConfig, method: str, seed: int) -> dict[str, Any]:
    """What identifies a run's training: method, seed and resolved config (a resumed
    checkpoint must match it)."""
    return {"method": method, "seed": seed, "config": to_dict(resolve(config, method))}


def _check_runs(out: Path, methods: Sequence[str], seeds: Sequence[int],
                config: TrainConfig, store: dict[str, Any], resume: bool,
                allow_new_data: bool) -> dict[Path, Checkpoint]:
    """Refuse, before any run trains, what would stop one of them later: a method or seed
    given twice, an existing run without ``resume``, a checkpoint of another config
    (:class:`CheckpointError`), or one trained on another version of ``store`` (the store
    entry opened now) unless ``allow_new_data``. Returns the checkpoints of the runs to
    resume, by run folder, read once."""
    for what, given in (("method", methods), ("seed", seeds)):
        twice = [v for i, v in enumerate(given) if v in given[:i]]
        if twice:
            raise ConfigError(f"{what} {twice[0]} is given twice")
    checked: dict[Path, Checkpoint] = {}
    for method in methods:
        for seed in seeds:
            folder = run_dir(out, method, seed)
            if not (folder / CHECKPOINT).exists():
                continue
            if not resume:
                raise ConfigError(f"{folder}: run exists; resume it (--resume) or choose "
                                  "another --out")
            checked[folder] = _resumable(folder / CHECKPOINT, _resolved(config, method, seed))
            old = checked[folder].meta.get("store") or {}
            if old and not same_version(old, store) and not allow_new_data:
                raise ConfigError(
                    f"{folder}: run was trained on store version {old.get('version')} "
                    f"({old.get('path')}), the store is now at version {store['version']} "
                    f"({store['path']}); resume with --allow-new-data to continue on the new "
                    "version (both recorded), or train into another --out")
    return checked


def _resumed_store(folder: Path, old: dict[str, Any] | None, new: dict[str, Any]
                   ) -> dict[str, Any]:
    """The ``store`` entry of a resumed run (checked by :func:`_check_runs`): the new one;
    where the run trained so far on another version, with that one listed under
    ``earlier``."""
    old = old or {}
    earlier = list(old.get("earlier", []))
    if not old or same_version(old, new):
        return {**new, "earlier": earlier} if earlier else new
    log.warning("%s: resumed on store version %s (trained on version %s so far)", folder,
                new["version"], old.get("version"))
    earlier.append({k: old.get(k) for k in ("path", "version", "created")})
    return {**new, "earlier": earlier}


def _restore(ckpt: Checkpoint, model: UNIC, optimizer: torch.optim.Optimizer,
             device: torch.device) -> tuple[int, dict[str, Any]]:
    """Load checkpoint ``ckpt`` (of this run's config: :func:`_resumable`) into ``model`` and
    ``optimizer``; returns its epoch and the checkpoint's metadata."""
    path = ckpt.path
    load_state(model, ckpt.section("model"), path)
    state: dict[int, dict[str, Tensor]] = {}
    try:
        for name, value in ckpt.section("optim").items():
            index, key = name.split(".", 1)
            state.setdefault(int(index), {})[key] = value.to(device) if value.dim() else value
        optimizer.load_state_dict({"state": state, "param_groups": ckpt.meta["optimizer"]})
        return int(ckpt.meta["epoch"]), ckpt.meta
    except (KeyError, ValueError, TypeError) as exc:
        raise CheckpointError(f"{path}: no usable optimiser state to resume from ({exc!r})"
                              ) from None


def _resumable(path: Path, resolved: dict[str, Any]) -> Checkpoint:
    """Checkpoint ``path``, refused (:class:`CheckpointError`) when of another method, seed or
    config than ``resolved`` (see :func:`_resolved`), naming the differing keys; how the run
    executes (``EXECUTION_KEYS``) may change."""
    ckpt = read_checkpoint(path)
    found = {"method": ckpt.meta.get("method"), "seed": ckpt.meta.get("seed"),
             "config": to_dict(ckpt.train_config())}
    diff = [k for k in config_diff(resolved, found)
            if k.removeprefix("config.") not in EXECUTION_KEYS]
    if diff:
        raise CheckpointError(f"{path}: checkpoint is of another config (differs in "
                              f"{', '.join(diff)}); resume it with the config it trained "
                              "with, or train into another --out")
    return ckpt


def _stepper(progress: Progress | None, total: int) -> Callable[[int, str | None], None]:
    """``advance(steps, text)`` that reports (steps done, ``total``, text) to ``progress``."""
    done, label = 0, ""

    def advance(steps: int, text: str | None) -> None:
        nonlocal done, label
        done, label = done + steps, text or label
        if progress is not None:
            progress(done, total, label)

    return advance


def train_runs(store: str | Path | Any, methods: Sequence[str], seeds: Sequence[int],
               out: str | Path, config: TrainConfig, resume: bool = False,
               progress: Progress | None = None,
               on_epoch: Callable[[EpochEvent], None] | None = None,
               allow_new_data: bool = False) -> list[RunResult]:
    """Train every method of ``methods`` with every seed of ``seeds`` into ``out``.

    ``store`` is a store folder (opened with ``store.open_store``) or an opened store.
    A seed outside 0 to 2^63 - 1 is a :class:`ConfigError`, raised before anything is
    written. ``resume`` continues runs that have a checkpoint (a finished run is not trained
    again); without it, an existing run folder is a :class:`ConfigError`; a run trained so far on
    another store version is refused unless ``allow_new_data`` (then both are recorded in
    its ``config.json`` and checkpoint: ``store.earlier``). ``progress(steps done,
    steps in all, text)`` is called after every step (rank 0). Each epoch's loss and each
    validation (as a compact table) are logged at INFO. ``on_epoch`` is called after every
    epoch's checkpoint. Under torchrun every process calls this; only rank 0 returns
    results.
    """
    for method in methods:  # an unknown method fails before any data is loaded
        for key in shadowed(config, method):
            log.warning("method %s sets %s itself; the protocol's value does not apply to it",
                        method, key)
    bad = [s for s in seeds if not 0 <= s <= MAX_SEED]
    if bad:  # a seed no generator takes fails before any run folder is made
        raise ConfigError(f"seed {bad[0]} is outside 0 to 2^63 - 1")
    device = resolve_device(config.device)
    world = _Dist.from_env(device)
    if config.threads:
        torch.set_num_threads(config.threads)
    if device.type == "cuda":
        os.environ.setdefault("CUBLAS_WORKSPACE_CONFIG", ":4096:8")
        torch.cuda.set_device(device)
    deterministic = torch.are_deterministic_algorithms_enabled()
    torch.use_deterministic_algorithms(True, warn_only=True)
    try:
        results = _train_all(store, methods, seeds, out, config, resume, progress, on_epoch,
                             world, device, allow_new_data)
        # Rank 0 still writes the summaries when the others are done. A rank that tears its
        # gloo group down and exits while a peer's group is alive can abort in C++
        # ("terminate called without an active exception", torch 2.13: bench.torchrun_teardown),
        # so every rank waits until all are done. On a failure torchrun stops the others.
        world.barrier()
        return results
    finally:
        torch.use_deterministic_algorithms(deterministic)
        if dist.is_initialized():
            dist.destroy_process_group()


def _train_all(store: str | Path | Any, methods: Sequence[str], seeds: Sequence[int],
               out: str | Path, config: TrainConfig, resume: bool, progress: Progress | None,
               on_epoch: Callable[[EpochEvent], None] | None, world: _Dist,
               device: torch.device, allow_new_data: bool = False) -> list[RunResult]:
    if isinstance(store, str | Path):
        from store import open_store

        store = open_store(store)
    store_path, opened = Path(store.path), store
    resumed = _check_runs(Path(out), methods, seeds, config, version_entry(opened), resume,
                          allow_new_data)
    data = load_frames(opened, "train", config.labels,
                       [resolve(config, m).model for m in methods])
    if len(data) < world.world:
        raise ConfigError(f"{store_path}: {len(data)} training frames, fewer than processes")
    val = load_validation(opened, config.labels, DEBUG_VAL_FRAMES if config.debug else None)
    log.info("%s (version %d): %d train frames, %d validation frames", store_path,
             opened.version, len(data), len(val))
    sample = min(config.train_eval_frames, DEBUG_VAL_FRAMES if config.debug else len(data))
    pick = np.random.default_rng(0).permutation(len(data))[:sample]  # the same for every run
    evals = _EvalSets(val, data.select(np.sort(pick)))
    total = sum(resolve(config, m).epochs * _steps(resolve(config, m), len(data))
                for m in methods) * len(seeds)

    def report(event: EpochEvent) -> None:
        name = f"{event.method} seed {event.seed} epoch {event.epoch}"
        log.info("%s: loss %.4f", name, event.loss)
        if event.validation is not None:
            log.info("%s validation:\n%s", name, _text(grid_table(event.validation)))
        if on_epoch is not None:
            on_epoch(event)

    results = []
    bar = _stepper(progress if world.main else None, total)
    for method in methods:
        for seed in seeds:
            results.append(_train_one(store_path, opened, data, evals, method, seed,
                                      Path(out), config, world, device, bar, report,
                                      resumed.get(run_dir(out, method, seed))))
    return results if world.main else []


def _text(table: Any) -> str:
    """A rich table as plain text, for the log."""
    from rich.console import Console

    console = Console(file=io.StringIO(), width=120, color_system=None)
    console.print(table)
    return console.file.getvalue().rstrip()
