"""How much contact-location information does each modality carry? On any store, real or sim.

    python -m bench.signal_information STORE [--epochs 80] [--seed 0] [--dropout P]
        [--json out.json]

For the contact frames of a store, a small network regresses the contact point (the centroid
of the frame's annotated contact points) from each subset of the modalities, trained on the
store's train split and scored on its held-out validation episodes (seen and unseen objects:
episode-level splits, so a model that memorises its training episodes scores no better).
The error is the mean distance, mm, between the regressed and the true point. Where the store
has the TCP pose in the camera frame (``tcp_pose``: a calibrated rig, or the simulated one),
the target is the contact point in the gripper frame, the frame the wrench and the gels
measure in; elsewhere it is the camera frame. Two more rows: the TCP position in the camera
frame regressed from the cloud alone (can the model learn the camera-to-gripper relation from
the visible gripper?), and the constant baseline (the training mean).

It also reports, per modality, the share of its variance that lies between episodes rather
than within them: near 1, a modality is a per-episode constant (a fingerprint a model can
memorise); the contact point itself is constant within an episode.

Networks: an MLP (2 x 256, ReLU) on the standardised flat modalities (rotation, wrench);
with the cloud, a PointNet (shared MLP 3-64-128, max pool) on its first 128 points (the store
keeps them in farthest-point order, so they cover the cloud) joins it, and with the gels a
small CNN (two 3 x 3 convolutions of 32 channels over the marker grid). AdamW, seeded,
stopped early on a fifth of the training episodes set aside.

With ``--dropout P`` every subset of two or more modalities is trained with each of them
dropped, per frame and independently, with probability P: its standardised input is set to
zero, its training mean (a zero-padded missing modality). The network then has to use each
modality without the others, as masked fusion makes UNIC do, and cannot lean on one
modality's per-episode fingerprint alone. Not a test: nothing is asserted.
"""

from __future__ import annotations

import argparse
import copy
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from scipy.spatial.transform import Rotation
from torch import nn

from bench.common import machine, run_main, write_json
from store import open_store
from store.reader import FrameArrays, Store
from store.schema import OBJECT_SETS
from unic.model import PAPER_MODALITIES

SUBSETS: tuple[tuple[str, ...], ...] = (
    ("wrench",), ("rotation", "wrench"), ("tactile",), ("wrench", "tactile"),
    ("rotation", "wrench", "tactile"), ("points",), ("points", "rotation"),
    ("points", "rotation", "wrench", "tactile"),
)
"""Modality subsets, in the order of the table (the last one: every paper modality)."""
CLOUD_POINTS = 128


@dataclass(frozen=True)
class Task:
    """What is regressed: ``target`` (F, 3) m for the frames ``rows`` of ``frames``."""

    name: str
    frame: str
    rows: np.ndarray
    target: np.ndarray


def contact_centroids(frames: FrameArrays) -> tuple[np.ndarray, np.ndarray]:
    """The contact frames (C,) (those with annotated contact points) and the centroid of each
    one's points, (C, 3) m in the camera frame."""
    offsets = frames.contact_offsets
    rows = np.flatnonzero(np.diff(offsets) > 0)
    centroid = np.stack([frames.contact_values[offsets[i]:offsets[i + 1]].mean(0)
                         for i in rows]) if len(rows) else np.zeros((0, 3))
    return rows, centroid


def contact_task(frames: FrameArrays) -> Task:
    """The contact centroid of the contact frames: in the gripper frame where the store has
    the TCP pose (for the frames that have it), else in the camera frame."""
    rows, centroid = contact_centroids(frames)
    tcp = frames.present.get("tcp_pose")
    gripper = tcp is not None and tcp[rows].mean() > 0.5  # a store that logs it
    if not gripper:
        return Task("contact point", "camera", rows, centroid)
    rows, centroid = rows[tcp[rows]], centroid[tcp[rows]]  # the frames with the pose
    pose = frames.values["tcp_pose"][rows].astype(np.float64)  # (F, 7): TCP in the camera
    rot = Rotation.from_quat(pose[:, 3:])  # TCP axes -> camera axes
    return Task("contact point", "gripper", rows, rot.inv().apply(centroid - pose[:, :3]))


def tcp_task(frames: FrameArrays) -> Task | None:
    """The TCP position in the camera frame, where the store has it."""
    if "tcp_pose" not in frames.present or not frames.present["tcp_pose"].any():
        return None
    rows = np.flatnonzero(frames.present["tcp_pose"])
    return Task("TCP position", "camera", rows, frames.values["tcp_pose"][rows, :3])


class Regressor(nn.Module):
    """MLP on flat features, with optional branches: a PointNet on a cloud, a small CNN on
    the two gels' marker maps (a map is a picture of the footprint: convolutions see its
    shape wherever it lies on the pad)."""

    def __init__(self, flat: int, cloud: bool, tactile: tuple[int, ...] | None,
                 out: int = 3) -> None:
        super().__init__()
        self.pointnet = nn.Sequential(nn.Linear(3, 64), nn.ReLU(), nn.Linear(64, 128)
                                      ) if cloud else None
        self.cnn = None
        if tactile is not None:
            fingers, h, w, c = tactile
            self.cnn = nn.Sequential(nn.Conv2d(fingers * c, 32, 3, padding=1), nn.ReLU(),
                                     nn.Conv2d(32, 32, 3, padding=1), nn.ReLU(), nn.Flatten(),
                                     nn.Linear(32 * h * w, 128), nn.ReLU())
        width = flat + (128 if cloud else 0) + (128 if tactile is not None else 0)
        self.mlp = nn.Sequential(nn.Linear(width, 256), nn.ReLU(), nn.Linear(256, 256),
                                 nn.ReLU(), nn.Linear(256, out))

    def forward(self, flat: torch.Tensor, cloud: torch.Tensor | None,
                tactile: torch.Tensor | None) -> torch.Tensor:
        """The standardised target (B, out) from the standardised flat features ``flat``
        (B, D), the cloud ``cloud`` (B, N, 3) and the gels' marker maps ``tactile``
        (B, fingers, H, W, 2), each of the last two None when the network has no branch
        for it."""
        parts = [flat]
        if self.pointnet is not None:
            parts.append(self.pointnet(cloud).amax(1))  # (B, 128)
        if self.cnn is not None:
            B, F, H, W, C = tactile.shape
            maps = tactile.permute(0, 1, 4, 2, 3).reshape(B, F * C, H, W)  # (B, F*C, H, W)
            parts.append(self.cnn(maps))  # (B, 128)
        return self.mlp(torch.cat(parts, 1))


def _flat(frames: FrameArrays, names: Sequence[str], rows: np.ndarray
          ) -> tuple[np.ndarray, dict[str, slice]]:
    """The flat modalities of ``names`` side by side (F, D), and each one's columns."""
    parts = {n: frames.values[n][rows].reshape(len(rows), -1) for n in names
             if n not in ("points", "tactile")}
    ends = np.cumsum([0, *(v.shape[1] for v in parts.values())])
    columns = {n: slice(int(ends[i]), int(ends[i + 1])) for i, n in enumerate(parts)}
    flat = (np.concatenate(list(parts.values()), 1) if parts
            else np.zeros((len(rows), 0), np.float32))
    return flat, columns


def fit(frames: FrameArrays, names: Sequence[str], task: Task, train: np.ndarray,
        held_out: dict[str, np.ndarray], epochs: int, seed: int,
        dropout: float = 0.0) -> dict[str, float]:
    """Train on ``train`` (indices into ``task.rows``) and return the mean error, mm, on the
    training frames and on each held-out set; ``dropout`` as the module says, for a subset of
    two or more modalities.

    A fifth of the training episodes is set aside to stop early: the network of the epoch
    with the lowest error there is the one scored (a diagnostic should measure what
    generalises, not how well an MLP memorises per-episode constants).
    """
    torch.manual_seed(seed)
    rows = task.rows
    episodes = np.unique(frames.episode_id[rows[train]])
    inner = set(np.random.default_rng(seed).permutation(episodes)[: max(len(episodes) // 5, 1)])
    is_inner = np.array([e in inner for e in frames.episode_id[rows[train]]])
    train, stop = train[~is_inner], train[is_inner]
    x, columns = _flat(frames, names, rows)
    x = x.astype(np.float32)
    mean, std = x[train].mean(0), x[train].std(0) + 1e-6
    x = torch.from_numpy((x - mean) / std)
    tactile = None
    if "tactile" in names:
        maps = frames.values["tactile"][rows].astype(np.float32)  # (F, 2, H, W, 2)
        flat_maps = maps[train].reshape(-1, maps.shape[-1])
        tactile = torch.from_numpy((maps - flat_maps.mean(0)) / (flat_maps.std(0) + 1e-6))
    cloud = None
    if "points" in names:
        pts = frames.values["points"][rows, :CLOUD_POINTS].astype(np.float32)
        centre = pts[train].reshape(-1, 3).mean(0)
        scale = pts[train].reshape(-1, 3).std(0).mean()
        cloud = torch.from_numpy((pts - centre) / scale)
    y_mean = task.target[train].mean(0)
    y_scale = task.target[train].std(0).mean() + 1e-9
    y = torch.from_numpy(((task.target - y_mean) / y_scale).astype(np.float32))
    model = Regressor(x.shape[1], cloud is not None,
                      None if tactile is None else tuple(tactile.shape[1:]))
    opt = torch.optim.AdamW(model.parameters(), lr=1e-3, weight_decay=1e-2)
    gen = torch.Generator().manual_seed(seed)
    batch = 128

    def error(idx: np.ndarray) -> float:
        if not len(idx):
            return float("nan")
        model.eval()
        with torch.no_grad():
            t = torch.from_numpy(idx)
            pred = model(x[t], None if cloud is None else cloud[t],
                         None if tactile is None else tactile[t]).numpy() * y_scale + y_mean
        model.train()
        return float(np.linalg.norm(pred - task.target[idx], axis=1).mean() * 1000)

    drop = _Dropout(names, columns, dropout if len(names) > 1 else 0.0, gen)
    best, best_state = np.inf, copy.deepcopy(model.state_dict())
    for _ in range(epochs):
        order = torch.from_numpy(train)[torch.randperm(len(train), generator=gen)]
        for i in range(0, len(order), batch):
            idx = order[i:i + batch]
            loss = (model(*drop(x[idx], None if cloud is None else cloud[idx],
                                None if tactile is None else tactile[idx])) - y[idx]
                    ).square().sum(1).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
        score = error(stop)
        if score < best:
            best, best_state = score, copy.deepcopy(model.state_dict())
    model.load_state_dict(best_state)
    return {"train": error(train), **{k: error(v) for k, v in held_out.items()}}


class _Dropout:
    """Zeroes each modality of a training batch per frame with probability ``p`` (the inputs
    are standardised, so zero is the training mean)."""

    def __init__(self, names: Sequence[str], columns: dict[str, slice], p: float,
                 gen: torch.Generator) -> None:
        self.p, self.gen, self.names, self.columns = p, gen, list(names), columns

    def __call__(self, flat: torch.Tensor, cloud: torch.Tensor | None,
                 tactile: torch.Tensor | None) -> tuple:
        if not self.p:
            return flat, cloud, tactile
        kept = {n: (torch.rand(len(flat), generator=self.gen) >= self.p).float()
                for n in self.names}
        flat = flat.clone()
        for n, cols in self.columns.items():
            flat[:, cols] *= kept[n][:, None]
        if cloud is not None:
            cloud = cloud * kept["points"][:, None, None]
        if tactile is not None:
            tactile = tactile * kept["tactile"][:, None, None, None, None]
        return flat, cloud, tactile


def between_share(frames: FrameArrays, name: str) -> float:
    """Share of a modality's variance (summed over channels) between episode means."""
    ok = frames.present[name]
    v = frames.values[name][ok].reshape(ok.sum(), -1).astype(np.float64)
    if len(v) < 2:
        return float("nan")
    ids = frames.episode_id[ok]
    _, inverse = np.unique(ids, return_inverse=True)
    means = np.stack([np.bincount(inverse, weights=v[:, c]) for c in range(v.shape[1])], 1)
    means /= np.bincount(inverse)[:, None]
    total = v.var(0).sum()
    within = ((v - means[inverse]) ** 2).mean(0).sum()
    return float(1.0 - within / total) if total > 0 else float("nan")


def splits(store: Store, frames: FrameArrays, rows: np.ndarray) -> tuple[np.ndarray,
                                                                          dict[str, np.ndarray]]:
    """Indices into ``rows``: train, and held-out per object set (the store's episode split)."""
    ep = {r["episode_id"]: r for r in store.episodes.iter_rows(named=True)}
    split = np.array([ep[e]["split"] for e in frames.episode_id[rows]])
    objects = np.array([ep[e]["object_set"] for e in frames.episode_id[rows]])
    train = np.flatnonzero(split == "train")
    held = {o: np.flatnonzero((split == "val") & (objects == o)) for o in OBJECT_SETS}
    return train, held


def information(store: Store, epochs: int, seed: int, dropout: float = 0.0) -> dict:
    """Every row of the diagnostic as a JSON-ready mapping."""
    frames = store.frames()
    available = [n for n in PAPER_MODALITIES if n in frames.values]
    task = contact_task(frames)
    train, held = splits(store, frames, task.rows)
    rows = [subset_row(frames, names, task, train, held, epochs, seed, dropout)
            for names in SUBSETS if set(names) <= set(available)]
    rows.append(constant_row(task, train, held))
    tcp = tcp_task(frames)
    if tcp is not None and "points" in available:
        t_train, t_held = splits(store, frames, tcp.rows)
        rows.append(subset_row(frames, ("points",), tcp, t_train, t_held, epochs, seed))
        rows.append(constant_row(tcp, t_train, t_held))
    return {"store": str(store.path), "version": store.version, "epochs": epochs, "seed": seed,
            "dropout": dropout,
            "frames": {"contact": len(task.rows), "train": len(train),
                       **{f"held_out_{k}": len(v) for k, v in held.items()}},
            "target_frame": task.frame, "rows": rows,
            "between_episode_share": {n: between_share(frames, n) for n in available}}


def subset_row(frames: FrameArrays, names: Sequence[str], task: Task, train: np.ndarray,
               held: dict[str, np.ndarray], epochs: int, seed: int,
               dropout: float = 0.0) -> dict:
    """The row of one input subset: :func:`fit` on the frames of ``train`` and ``held`` where
    every modality of ``names`` is present."""
    keep = np.logical_and.reduce([frames.present[n][task.rows] for n in names])
    errors = fit(frames, names, task, train[keep[train]],
                 {k: v[keep[v]] for k, v in held.items()}, epochs, seed, dropout)
    return {"target": f"{task.name} ({task.frame} frame)", "inputs": list(names),
            **{f"{k}_mm": v for k, v in errors.items()}}


def constant_row(task: Task, train: np.ndarray, held: dict[str, np.ndarray]) -> dict:
    """The baseline row: the training mean as the prediction for every frame."""
    mean = task.target[train].mean(0)
    errors = {k: float(np.linalg.norm(task.target[v] - mean, axis=1).mean() * 1000)
              if len(v) else float("nan") for k, v in {"train": train, **held}.items()}
    return {"target": f"{task.name} ({task.frame} frame)", "inputs": ["constant"],
            **{f"{k}_mm": v for k, v in errors.items()}}


def format_table(info: dict) -> str:
    """The rows as a Markdown table."""
    lines = ["| target | inputs | train (mm) | held-out seen (mm) | held-out unseen (mm) |",
             "|---|---|---:|---:|---:|"]
    for r in info["rows"]:
        lines.append(f"| {r['target']} | {' + '.join(r['inputs'])} | {r['train_mm']:.1f} | "
                     f"{r['seen_mm']:.1f} | {r['unseen_mm']:.1f} |")
    share = ", ".join(f"{k} {v:.2f}" for k, v in info["between_episode_share"].items())
    return "\n".join(lines) + f"\n\nShare of variance between episodes: {share}."


def diagnostic_parser(doc: str) -> argparse.ArgumentParser:
    """The command line every regression diagnostic shares (described by the first line of
    ``doc``): the store, the regressors' epochs, seed and threads, and ``--json``."""
    p = argparse.ArgumentParser(description=doc.split("\n")[0])
    p.add_argument("store", type=Path)
    p.add_argument("--epochs", type=int, default=80)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--json", type=Path, help="also write the figures here")
    return p


def run_diagnostic(args: argparse.Namespace, compute: Callable[[Store], dict],
                   table: Callable[[dict], str]) -> None:
    """Run ``compute`` on the store of ``args`` (from :func:`diagnostic_parser`), timed, with
    the machine; print its figures as ``table`` renders them, and write them to ``--json``."""
    torch.set_num_threads(args.threads)
    host = machine()
    print(host)
    tic = time.perf_counter()
    info = compute(open_store(args.store))
    info["machine"], info["seconds"] = host, time.perf_counter() - tic
    print(f"{info['store']} (version {info['version']}), {info['frames']}")
    print(table(info))
    print(f"{info['seconds']:.0f} s")
    if args.json:
        write_json(args.json, info)


def main() -> None:
    """Command line: train the regressors, print (and with --json write) their errors."""
    p = diagnostic_parser(__doc__)
    p.add_argument("--dropout", type=float, default=0.0,
                   help="drop each modality of a multi-modality subset with this probability "
                        "per training frame (default 0: never)")
    args = p.parse_args()
    if not 0.0 <= args.dropout < 1.0:
        p.error(f"--dropout must lie in [0, 1), got {args.dropout}")
    run_diagnostic(args, lambda store: information(store, args.epochs, args.seed, args.dropout),
                   format_table)


if __name__ == "__main__":
    run_main(main)
