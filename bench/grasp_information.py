"""How much of the contact location lies in the grasp, and how much of the grasp do the gels show?

    python -m bench.grasp_information STORE [--recording DIR] [--epochs 80] [--seed 0]
        [--json out.json]

`bench.signal_information` finds that the gels add nothing to rotation + wrench on the
`bench` store. Two readings fit that: the grasp (how the object sits in the hand) holds little
of the contact location beyond what rotation and wrench give, or it holds much that the gels do
not show. A simulated store tells them apart, because its recording's manifest rebuilds every
episode's grasp exactly (``record.sim.rig.build_world``, as the recorder built it; each store
episode's seed, object and contact labels are checked against the rebuilt world). With the
same regressor, splits and early stopping as `bench.signal_information`
(:func:`bench.signal_information.fit`):

- the contact point in the gripper frame from rotation + wrench, then with the gels, with the
  object's identity, with the true grasp pose (the object's rotation and position in the tool
  frame), and with both: the last is the ceiling of what a perfect in-hand pose sensor could
  add; the gap between the gels' row and it is what the gels do not show;
- the grasp position (the object frame's origin in the tool frame, mm) from the gels, from
  rotation + wrench, and from both: how much of where the object sits the gels reveal;
- for the frames whose object touches the table with one contact, the contact point by
  geometry with no learning at all: the object touches the flat table where it reaches
  lowest, which the gripper's rotation, the grasp and the object's mesh fix
  (:func:`table_geometry`). It says how much of the contact location those inputs hold; two
  more columns give every row's error on those frames alone.

The object's identity is a one-hot code over the training split's objects, so it is all zeros
for an unseen object: its rows mean something on seen objects only. Simulated stores only (a
real store has no exact grasp). Not a test: nothing is asserted.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from bench.common import run_main
from bench.signal_information import (
    Task,
    constant_row,
    contact_task,
    diagnostic_parser,
    run_diagnostic,
    splits,
    subset_row,
)
from record.sim.config import RigConfig
from record.sim.contact import support_region
from record.sim.dataset import MANIFEST
from record.sim.objects import grasped_object
from record.sim.rig import build_world, plan_episodes
from store.config import merge
from store.errors import DataError
from store.reader import FrameArrays, Store

CONTACT_ROWS: tuple[tuple[str, ...], ...] = (
    ("rotation", "wrench"), ("rotation", "wrench", "tactile"), ("rotation", "wrench", "object"),
    ("rotation", "wrench", "grasp_pose"), ("rotation", "wrench", "grasp_pose", "object"),
    ("grasp_pose", "object"),
)
"""Input subsets for the contact point, in the order of the table."""
POSITION_ROWS: tuple[tuple[str, ...], ...] = (
    ("tactile",), ("rotation", "wrench"), ("rotation", "wrench", "tactile"),
)
"""Input subsets for the grasp position."""


def recording_of(store: Store, recording: Path | None) -> Path:
    """The recording folder ``store`` was ingested from (its first episode's), or ``recording``."""
    if recording is None:
        recording = Path(store.episodes["source"][0]).parent
    if not (recording / MANIFEST).is_file():
        raise DataError(f"{recording}: no {MANIFEST}; is it a simulated recording? "
                        "(--recording names the folder)")
    return recording


def grasps(store: Store, recording: Path) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Each store episode's grasp, ``episode_id -> (rot (3, 3), pos (3,) m)``: the object's
    pose in the tool frame, rebuilt from the recording's manifest."""
    path = recording / MANIFEST
    try:
        manifest = json.loads(path.read_text())
        config, seed = manifest["config"], int(manifest["seed"])
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, TypeError, KeyError,
            ValueError):
        raise DataError(f"{path}: not a readable recording manifest (config and seed)"
                        ) from None
    cfg = merge(RigConfig(), config, str(path))
    plan = {s.episode_id: s for s in plan_episodes(cfg, seed)}
    out = {}
    for row in store.episodes.iter_rows(named=True):
        spec = plan.get(row["episode_id"])
        same = spec is not None and (spec.seed, spec.object) == (row["seed"], row["object"])
        scenario = build_world(spec, cfg, spec.frames / cfg.timing.rate_hz)[0] if same else None
        # the labels the recorder wrote must come out of the rebuilt world again
        if scenario is None or (scenario.kind, scenario.surface_kind) != (
                row["contact_kind"], row["contact_surface"]):
            raise DataError(f"{path}: its plan does not rebuild episode {row['episode_id']} "
                            f"(seed {row['seed']}, {row['object']}, {row['contact_kind']} "
                            "contact); the store was not ingested from this recording")
        out[spec.episode_id] = (scenario.grasp.rot, scenario.grasp.pos)
    return out


def with_grasp(store: Store, frames: FrameArrays,
               grasp: dict[str, tuple[np.ndarray, np.ndarray]]) -> FrameArrays:
    """``frames`` with two more flat inputs: ``grasp_pose`` (F, 12), the grasp's rotation
    matrix and position (mm), and ``object`` (F, K), the one-hot identity over the training
    split's K objects."""
    rot = np.stack([grasp[e][0].ravel() for e in frames.episode_id])  # (F, 9)
    pos = np.stack([grasp[e][1] for e in frames.episode_id])  # (F, 3) m
    pose = np.concatenate([rot, pos * 1e3], 1).astype(np.float32)
    episodes = store.episodes
    names = sorted(set(episodes.filter(episodes["split"] == "train")["object"]))
    obj = dict(zip(episodes["episode_id"], episodes["object"], strict=True))
    onehot = np.array([[obj[e] == n for n in names] for e in frames.episode_id], np.float32)
    every = np.ones(len(frames), bool)
    return dataclasses.replace(frames, values={**frames.values, "grasp_pose": pose,
                                               "object": onehot},
                               present={**frames.present, "grasp_pose": every, "object": every})


def table_geometry(store: Store, frames: FrameArrays, task: Task,
                   grasp: dict[str, tuple[np.ndarray, np.ndarray]]) -> np.ndarray:
    """The contact point of each of ``task``'s frames that touches the table with one
    contact, by geometry alone (F, 3) m, gripper frame; NaN for the other frames.

    The object rests on the flat table, so it touches it where it reaches lowest: the support
    set of its mesh along the world's down direction (``record.sim.contact.support_region``,
    the set the recorder annotates from), which the gripper's rotation and the grasp turn
    into the object frame. No learning: what rotation + grasp + object shape determine.
    """
    episodes = {r["episode_id"]: r for r in store.episodes.iter_rows(named=True)}
    out = np.full((len(task.rows), 3), np.nan)
    down = np.array([0.0, 0.0, -1.0])  # base_link's axes are the world's (docs/recording.md)
    for i, row in enumerate(task.rows):
        ep = episodes[frames.episode_id[row]]
        if (ep["contact_surface"] != "table" or ep["contact_kind"] == "chain"
                or not frames.present["rotation"][row]):
            continue
        rot, pos = grasp[ep["episode_id"]]
        tool = Rotation.from_quat(frames.values["rotation"][row]).as_matrix()  # G -> world
        region = support_region(grasped_object(ep["object"]), (tool @ rot).T @ down)
        out[i] = rot @ region.mean(0) + pos
    return out


def information(store: Store, recording: Path, epochs: int, seed: int) -> dict:
    """Every row of the diagnostic as a JSON-ready mapping."""
    grasp = grasps(store, recording)
    frames = with_grasp(store, store.frames(), grasp)
    contact = contact_task(frames)
    if contact.frame != "gripper":
        raise DataError(f"{store.path}: no TCP pose in the camera frame, so no gripper-frame "
                        "contact point")
    position = Task("grasp position", "gripper", contact.rows,
                    frames.values["grasp_pose"][contact.rows, 9:].astype(np.float64) / 1e3)
    geometry = table_geometry(store, frames, contact, grasp)
    table = ~np.isnan(geometry[:, 0])
    train, held = splits(store, frames, contact.rows)
    held |= {f"{k}_table": v[table[v]] for k, v in held.items()}
    rows = []
    for task, subsets in ((contact, CONTACT_ROWS), (position, POSITION_ROWS)):
        rows += [subset_row(frames, names, task, train, held, epochs, seed) for names in subsets]
        rows.append(constant_row(task, train, held))
    miss = np.linalg.norm(geometry - contact.target, axis=1) * 1e3  # (F,), NaN off the table
    rows.append({"target": "contact point (gripper frame)",
                 "inputs": ["rotation", "grasp_pose", "object mesh (geometry, no learning)"],
                 "train_mm": float(np.nanmean(miss[train])), "seen_mm": None,
                 "unseen_mm": None,  # the geometry holds for table contacts only
                 **{f"{k}_mm": float(np.nanmean(miss[v])) for k, v in held.items()
                    if k.endswith("_table")}})
    return {"store": str(store.path), "version": store.version, "recording": str(recording),
            "epochs": epochs, "seed": seed,
            "frames": {"contact": len(contact.rows), "train": len(train),
                       **{f"held_out_{k}": len(v) for k, v in held.items()}},
            "rows": rows}


def format_table(info: dict) -> str:
    """The rows as a Markdown table."""
    columns = ("train", "seen", "unseen", "seen_table", "unseen_table")
    lines = ["| target | inputs | train (mm) | held-out seen (mm) | held-out unseen (mm) | "
             "seen, table contacts (mm) | unseen, table contacts (mm) |",
             "|---|---|---:|---:|---:|---:|---:|"]
    for r in info["rows"]:
        cells = " | ".join("–" if r[f"{c}_mm"] is None else f"{r[f'{c}_mm']:.1f}"
                           for c in columns)
        lines.append(f"| {r['target']} | {' + '.join(r['inputs'])} | {cells} |")
    return "\n".join(lines)


def main() -> None:
    """Command line: rebuild the grasps, train the regressors, print (and with --json write)
    their errors."""
    p = diagnostic_parser(__doc__)
    p.add_argument("--recording", type=Path,
                   help="the simulated recording the store was ingested from (default: the "
                        "folder of its first episode's MCAP file)")
    args = p.parse_args()
    run_diagnostic(args, lambda store: information(
        store, recording_of(store, args.recording), args.epochs, args.seed), format_table)


if __name__ == "__main__":
    run_main(main)
