"""The inference API a robot program calls: checkpoint in, raw sensor frames in, contact out.

    est = ContactEstimator.load("runs/unic/seed0")     # warmed up: the first call is fast
    pred = est.predict(points=cloud, rotation=quat, wrench=ft, tactile=(left, right))
    pred.affordance   # (B, M) in [-1, 1], one value per point of pred.points (B, M, 3)
    pred.patches[0]   # (K, 3) contact patch of frame 0, metres, camera frame
    est.predict(points=cloud, transform=T_base_camera).patches[0]   # the same in base_link

Inputs are given by modality name; any subset of the model's modalities may be given (``None``,
left out, or named in ``missing=(...)``: missing, replaced by mask tokens; ``points`` is
required). ``points`` is a raw cloud of any size (N, 3), as the sensor gives it: it is cropped
and farthest-point sampled to the model's M points exactly as the training store's clouds
were (:mod:`store.preprocess`, with the parameters the checkpoint carries); ``sampled=True``
takes clouds that are already the model's M points (a store's frames). Inputs are validated:
a wrong shape, NaN or infinity is an :class:`InputError` naming the input and the expected
shape, never a wrong map.

Backends (``backend=``): ``onnx`` (the default on the CPU) exports the model with
``torch.export`` to ONNX (a graph of batch 1 at load, one of any batch size on the first
batch) and runs it in ONNX Runtime, one graph for every set of missing modalities (they are an
input); ``trace`` runs a frozen TorchScript trace per set of missing modalities with their
encoders left out (deprecated by torch 2.13; the default on a GPU); ``eager`` runs the model
itself, the reference. All give the eager map to float rounding
(tested). See docs/model.md for the latency figures.
"""

from __future__ import annotations

import logging
import warnings
from collections.abc import Callable, Collection, Iterable
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch
from torch import Tensor

from store.errors import ConfigError, DataError
from store.modalities import REFERENCE, modalities
from store.preprocess import Preprocess, crop, frame_rng, sample
from unic.checkpoint import Checkpoint, build_model, read_checkpoint
from unic.heads import Prediction
from unic.kernels import cell_members
from unic.model import UNIC, ModelConfig

__all__ = ["BACKENDS", "Backend", "ContactEstimator", "InputError", "Skipping",
           "rigid_transform"]

Backend = Literal["onnx", "trace", "eager"]
BACKENDS: tuple[str, ...] = ("onnx", "trace", "eager")

_UNIT_TOLERANCE = 1e-3  # |norm(q) - 1| above this is not a unit quaternion
_WARMUP_CALLS = {"onnx": 2, "trace": 8, "eager": 1}
"""Calls until a backend is as fast as it gets (TorchScript's profiling executor specialises
and fuses over its first calls)."""
Runner = Callable[[dict[str, np.ndarray], int], Tensor]
"""``run(values, batch)``: the model's output for the given modalities' (B, ...) arrays."""


class InputError(DataError, ValueError):
    """A frame that does not fit the model: wrong shape, NaN/inf, unknown modality."""


class Skipping(torch.nn.Module):
    """``model`` with the modalities ``skip`` missing from every frame (encoders not run), on
    positional tensors (what tracing and exporting take): the inputs of ``used`` in order, then
    ``present`` (B, len(used)) bool, then (``cells``) the cloud encoder's cells (B, T, M) of
    :func:`unic.kernels.cell_members`."""

    def __init__(self, model: UNIC, skip: tuple[str, ...], cells: bool = False) -> None:
        super().__init__()
        self.model, self.skip, self.cells = model, skip, cells
        self.used = [n for n in model.cfg.modalities if n not in skip or n == REFERENCE]

    def forward(self, *args: Tensor) -> Tensor:
        *values, present = args[:-1] if self.cells else args
        inputs = dict(zip(self.used, values, strict=True))
        flags = {n: present[:, i] for i, n in enumerate(self.used)}
        return self.model(inputs, flags, skip=self.skip,
                          members=args[-1] if self.cells else None)


class ContactEstimator:
    """A trained model ready for inference on ``device`` with ``backend`` (default: ``onnx``
    on the CPU, ``trace`` on a GPU).

    ``preprocess`` is the crop and sampling a raw cloud gets (the training store's; defaults
    if not given), ``checkpoint`` the :class:`~unic.checkpoint.Checkpoint` the model was loaded
    from (``meta["method"]``, ``train_config()``) or None, and ``preprocess_source`` where
    :meth:`load` found the preprocessing (see :meth:`Checkpoint.preprocess`). ``threads`` is
    the ONNX Runtime intra-op thread count for single frames (see :func:`_ort_session`).
    """

    def __init__(self, model: UNIC, device: str | torch.device = "cpu",
                 backend: Backend | None = None, checkpoint: Checkpoint | None = None,
                 preprocess: Preprocess | None = None, threads: int = 1):
        self.device = torch.device(device)
        backend = backend or ("onnx" if self.device.type == "cpu" else "trace")
        if backend not in BACKENDS:
            raise ConfigError(f"unknown inference backend {backend!r} (backends: "
                              f"{', '.join(BACKENDS)})")
        if backend == "onnx" and self.device.type != "cpu":
            raise ConfigError(f"backend 'onnx' runs on the CPU; use 'trace' or 'eager' on "
                              f"{self.device}")
        self.model = model.to(self.device).eval()
        self.backend = backend
        self.checkpoint = checkpoint
        self.preprocess = preprocess or Preprocess()
        self.preprocess_source = "given" if preprocess else "defaults"
        if threads < 1:
            raise ConfigError(f"threads must be >= 1, got {threads}")
        self.threads = threads
        self._runners: dict[tuple[str, ...], Runner] = {}
        self._cloud_norm: tuple[np.ndarray, np.ndarray] | None = None

    @classmethod
    def load(cls, checkpoint: str | Path, device: str | torch.device = "cpu",
             backend: Backend | None = None, expected: ModelConfig | None = None,
             warm_up: bool = True, threads: int = 1) -> ContactEstimator:
        """Load a checkpoint file or run folder, and (``warm_up``) prepare the fast path for
        frames with every modality, so that the first :meth:`predict` is as fast as the
        hundredth. Raises :class:`store.errors.CheckpointError`, also when ``expected`` is
        given and the checkpoint's architecture differs from it."""
        ckpt = read_checkpoint(checkpoint)
        preprocess, source = ckpt.preprocess()
        est = cls(build_model(ckpt, expected), device, backend, ckpt, preprocess, threads)
        est.preprocess_source = source
        if warm_up:
            est.warm_up()
        return est

    @property
    def modalities(self) -> tuple[str, ...]:
        """The modalities the model uses (others given to :meth:`predict` are ignored)."""
        return self.model.cfg.modalities

    @property
    def frame_threads(self) -> int:
        """CPU threads one frame's forward pass runs on: ``threads`` in the ONNX backend's
        session of batch 1, torch's thread count in the other backends."""
        return self.threads if self.backend == "onnx" else torch.get_num_threads()

    def missing_sets(self) -> list[tuple[str, ...]]:
        """Every set of missing modalities a frame can have (the cloud is never missing): what
        to :meth:`warm_up` for a stream whose sensors may drop out."""
        others = [n for n in self.modalities if n != REFERENCE]
        return [tuple(n for i, n in enumerate(others) if mask >> i & 1)
                for mask in range(2 ** len(others))]

    def predict(self, missing: Collection[str] = (), sampled: bool = False,
                rng: np.random.Generator | None = None, transform: Any = None,
                **inputs: Any) -> Prediction:
        """Contact of one frame or a batch of B frames.

        ``inputs`` by modality name, each with a leading B for a batch: ``points`` a raw cloud
        (N, 3) / (B, N, 3) in metres, camera frame (``sampled``: already the model's (M, 3)
        points); ``rotation`` (4,) unit quaternion (x, y, z, w); ``wrench`` (6,) N and N*m;
        ``tactile`` (2, H, W, 2) mm, or the pair (left, right) of (H, W, 2) marker fields;
        ``None``, left out, or a name in ``missing``: that modality is missing. ``rng`` draws
        the sampling's start points (default: the training store's sampling seed; ingest's
        choice for a recorded frame is ``store.preprocess.frame_rng(seed, episode_id,
        stamp_ns)``). ``transform`` (4, 4) maps the returned points and patches from the
        camera frame to another (:meth:`Prediction.transformed`).
        """
        values, skip, batch = self._inputs(inputs, missing, sampled, rng)
        to = rigid_transform(transform) if transform is not None else None
        with torch.inference_mode():
            out = self._runner(skip)(values, batch).float().cpu()
        pred = self.model.head.decode(out, torch.from_numpy(values[REFERENCE]))
        return pred if to is None else pred.transformed(to)

    def crop(self, cloud: Any) -> np.ndarray:
        """The points (K, 3) of one raw cloud (N, 3) inside the training store's crop box,
        invalid returns (NaN, infinite, the origin) removed."""
        xyz = _array(REFERENCE, cloud)
        if xyz.ndim != 2 or xyz.shape[1] != 3:
            raise InputError(f"{REFERENCE}: shape {xyz.shape}, expected (N, 3) for one raw "
                             f"cloud")
        return crop(tuple(xyz.T), self.preprocess.crop)

    def sample(self, cropped: np.ndarray, rng: np.random.Generator | None = None
               ) -> np.ndarray:
        """The model's M points (M, 3) of a cropped cloud (K, 3), sampled as the training
        store's clouds were; fewer than the store's ``min_points`` is an :class:`InputError`
        (ingest drops such a frame)."""
        cfg = self.preprocess.sampling
        if len(cropped) < cfg.min_points:
            box = self.preprocess.crop
            raise InputError(f"{REFERENCE}: {len(cropped)} points inside the crop box (x "
                             f"{list(box.x)}, y {list(box.y)}, z {list(box.z)} m), fewer "
                             f"than {cfg.min_points}")
        return sample(cropped, cfg, frame_rng(cfg.seed, "", 0) if rng is None else rng)[0]

    def warm_up(self, missing_sets: Iterable[Collection[str]] = ((),)) -> None:
        """Build the fast path of each set of missing modalities (default: none missing) and
        run it until it is as fast as it gets, on a synthetic raw frame."""
        frame = self._synthetic_frame()
        for missing in missing_sets:
            for _ in range(_WARMUP_CALLS[self.backend]):
                self.predict(missing=tuple(missing), **frame)

    # ------------------------------------------------------------------ internals

    def _synthetic_frame(self) -> dict[str, np.ndarray]:
        """A raw frame of the model's inputs: 2M points spread over the crop box, the identity
        rotation, zeros elsewhere."""
        box, rng = self.preprocess.crop, np.random.default_rng(0)
        m = self.preprocess.sampling.points
        frame = {REFERENCE: rng.uniform([box.x[0], box.y[0], box.z[0]],
                                        [box.x[1], box.y[1], box.z[1]], (2 * m, 3))}
        for name in self.modalities:
            if name != REFERENCE:
                frame[name] = np.zeros(self.model.shapes[name], np.float32)
        if "rotation" in frame:
            frame["rotation"] = np.array([0.0, 0.0, 0.0, 1.0], np.float32)
        return frame

    def _runner(self, skip: tuple[str, ...]) -> Runner:
        """The backend's forward pass for frames missing ``skip`` (built on first use)."""
        key = () if self.backend == "onnx" else skip  # one ONNX graph serves every set
        if key not in self._runners:
            build = {"onnx": self._onnx, "trace": self._trace, "eager": self._eager}
            self._runners[key] = build[self.backend](key)
        return self._runners[key]

    def _torch_args(self, module: Skipping, values: dict[str, np.ndarray],
                    batch: int) -> tuple[Tensor, ...]:
        tensors = [torch.from_numpy(values[n]).to(self.device) for n in module.used]
        tensors.append(torch.ones(batch, len(module.used), dtype=torch.bool, device=self.device))
        if module.cells:
            tensors.append(torch.from_numpy(self._cells(values[REFERENCE])).to(self.device))
        return tuple(tensors)

    def _cells(self, points: np.ndarray) -> np.ndarray:
        """The cloud encoder's cells (B, T, M) for the sampled clouds ``points`` (B, M, 3)."""
        if self._cloud_norm is None:  # read once, as the export reads the weights once
            norm = self.model.norm[REFERENCE]
            self._cloud_norm = norm.mean.cpu().numpy(), norm.std.cpu().numpy()
        return cell_members(points, *self._cloud_norm, self.model.cfg.tokens)

    def _eager(self, skip: tuple[str, ...]) -> Runner:
        module = Skipping(self.model, skip).eval()
        return lambda values, batch: module(*self._torch_args(module, values, batch))

    def _trace(self, skip: tuple[str, ...]) -> Runner:
        """A frozen TorchScript trace of the model with the ``skip`` encoders left out."""
        module = Skipping(self.model, skip).eval()
        example = self._torch_args(module, self._example(1), 1)
        with warnings.catch_warnings(), torch.no_grad():
            # TorchScript is deprecated (torch 2.13 warns); kept as the GPU and reference path.
            warnings.simplefilter("ignore", torch.jit.TracerWarning)
            warnings.simplefilter("ignore", DeprecationWarning)
            traced = torch.jit.freeze(torch.jit.trace(module, example, check_trace=False))
        return lambda values, batch: traced(*self._torch_args(module, values, batch))

    def _onnx(self, skip: tuple[str, ...]) -> Runner:
        """The model exported by ``torch.export`` to ONNX (``present`` an input) in ONNX
        Runtime: single frames in a graph of static batch 1 in a session of ``threads``,
        batches in a graph of dynamic batch size in a session of torch's thread count, exported
        on the first batch (see :func:`_ort_session`). The point encoder's cells are computed
        before the graph by a compiled kernel (:mod:`unic.kernels`) and fed to it."""
        module = Skipping(self.model, (), cells=True).eval()
        shapes = self.model.shapes
        single = _ort_session(self._export(module, dynamic=False), self.threads)
        batched: list[Any] = []  # its session, made on the first batch

        def run(values: dict[str, np.ndarray], batch: int) -> Tensor:
            feed = {n: values[n] if n in values else np.zeros((batch, *shapes[n]), np.float32)
                    for n in module.used}
            feed["present"] = np.repeat(np.array([[n in values for n in module.used]]), batch,
                                        axis=0)  # (B, K)
            feed["cells"] = self._cells(values[REFERENCE])
            if batch > 1 and not batched:
                batched.append(_ort_session(self._export(module, dynamic=True),
                                            torch.get_num_threads()))
            return torch.from_numpy((single if batch == 1 else batched[0]).run(None, feed)[0])

        return run

    def _export(self, module: Skipping, dynamic: bool) -> bytes:
        """``module`` as a serialised ONNX graph, of dynamic batch size or of batch 1 (whose
        static shapes let ONNX Runtime fold and fuse more: 0.1 ms of a frame's 1.2 ms)."""
        size = 2 if dynamic else 1  # an example of batch 1 fixes the batch size
        example = self._torch_args(module, self._example(size), size)
        batch = torch.export.Dim("batch", min=1, max=4096)
        dims = (tuple({0: batch} for _ in example),) if dynamic else None
        names = [*module.used, "present", *(["cells"] if module.cells else [])]
        # The exporter's notes ("torchvision is not installed", onnx_ir's hundreds of INFO
        # lines on merged initialisers) are not the user's: errors only, during the export.
        loggers = [logging.getLogger(n) for n in ("torch.onnx", "onnx_ir", "onnxscript")]
        levels = [lg.level for lg in loggers]
        for lg in loggers:
            lg.setLevel(logging.ERROR)
        try:
            with warnings.catch_warnings(), torch.no_grad():
                warnings.simplefilter("ignore")
                program = torch.onnx.export(module, example, dynamo=True, input_names=names,
                                            output_names=["out"], verbose=False,
                                            dynamic_shapes=dims)
        finally:
            for lg, level in zip(loggers, levels, strict=True):
                lg.setLevel(level)
        return program.model_proto.SerializeToString()

    def _example(self, batch: int) -> dict[str, np.ndarray]:
        """``batch`` copies of the synthetic frame, sampled: what tracing and export see."""
        frame = self._synthetic_frame()
        frame[REFERENCE] = self.sample(self.crop(frame[REFERENCE]))
        return {n: np.repeat(v[None].astype(np.float32), batch, axis=0)
                for n, v in frame.items()}

    def _inputs(self, given: dict[str, Any], missing: Collection[str], sampled: bool,
                rng: np.random.Generator | None
                ) -> tuple[dict[str, np.ndarray], tuple[str, ...], int]:
        """Validated (B, ...) float32 arrays of the used modalities that are present (the
        cloud cropped and sampled unless ``sampled``), the missing modalities, and B.

        Checks run in NumPy (cheaper than torch ops on arrays this small). Inputs the model will
        not read (missing, or registered modalities it does not use) are not converted; a name
        that is no registered modality is an error.
        """
        known = {m.name for m in modalities()}
        unknown = sorted((set(missing) | set(given)) - known)
        if unknown:
            raise InputError(f"unknown modality {unknown[0]!r} (modalities: "
                             f"{', '.join(sorted(known))})")
        if given.get(REFERENCE) is None or REFERENCE in missing:
            raise InputError(f"{REFERENCE}: required (the affordance map is defined on them)")
        skip = tuple(n for n in self.modalities if n in missing or given.get(n) is None)
        xyz = _array(REFERENCE, given[REFERENCE])
        if not sampled:
            if xyz.ndim not in (2, 3) or xyz.shape[-1] != 3:
                raise InputError(f"{REFERENCE}: shape {xyz.shape}, expected (N, 3) for one raw "
                                 f"cloud or (B, N, 3) for a batch")
            clouds = [xyz] if xyz.ndim == 2 else list(xyz)
            picked = np.stack([self.sample(self.crop(c), rng) for c in clouds])  # (B, M, 3)
            xyz = picked[0] if xyz.ndim == 2 else picked
        single = xyz.ndim == len(self.model.shapes[REFERENCE])
        batch = 1 if single else xyz.shape[0]
        values = {}
        for name in (n for n in self.modalities if n not in skip):
            a = xyz if name == REFERENCE else _array(name, given[name])
            want = self.model.shapes[name] if single else (batch, *self.model.shapes[name])
            if a.shape != want:
                form = "one frame" if single else f"a batch of {batch} frames (from points)"
                raise InputError(f"{name}: shape {a.shape}, expected {want} for {form}")
            if not np.isfinite(a).all():
                raise InputError(f"{name}: contains NaN or infinity")
            a = a[None] if single else a
            values[name] = np.ascontiguousarray(
                _canonical_quaternion(a) if name == "rotation" else a)
        return values, skip, batch


def _ort_session(graph: bytes, threads: int) -> Any:
    """An ONNX Runtime session of ``graph`` on the CPU with ``threads`` intra-op threads.

    One frame's forward is bound by per-operator overhead (about 350 small nodes): a second
    thread gains 13 % there (1.06 against 1.22 ms), while its spin-waiting between operators
    takes a core from the robot program beside it (``bench.live_latency``: p99 31.4 against
    29.0 ms). A batch of 64 gains 1.3x from it (0.73 against 0.93 ms a frame). Measured in
    docs/model.md, "Latency".
    """
    import onnxruntime as ort

    options = ort.SessionOptions()
    options.intra_op_num_threads = threads
    options.inter_op_num_threads = 1
    options.log_severity_level = 3  # warnings of the graph optimiser are not the user's
    return ort.InferenceSession(graph, options, providers=["CPUExecutionProvider"])


def _array(name: str, value: Any) -> np.ndarray:
    """``value`` (array-like or tensor) as a float32 NumPy array."""
    if isinstance(value, Tensor):
        value = value.detach().cpu().numpy()
    try:
        return np.asarray(value, dtype=np.float32)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{name}: not a numeric array ({exc})") from None


def _canonical_quaternion(q: np.ndarray) -> np.ndarray:
    """Unit quaternions (B, 4) with w >= 0 (the store's convention); others are refused."""
    norm = np.linalg.norm(q, axis=1)
    if (np.abs(norm - 1) > _UNIT_TOLERANCE).any():
        worst = norm[np.argmax(np.abs(norm - 1))]
        raise InputError(f"rotation: not a unit quaternion (norm {worst:.4g})")
    return np.where(q[:, 3:] < 0, -q, q).astype(np.float32)


def rigid_transform(value: Any, name: str = "transform") -> np.ndarray:
    """``value`` as a rigid transform (4, 4) float64 (an orthonormal rotation, a translation,
    last row 0 0 0 1); anything else is an :class:`InputError` naming ``name``."""
    t = np.asarray(value, dtype=np.float64) if not isinstance(value, Tensor) else (
        value.detach().cpu().double().numpy())
    if t.shape != (4, 4) or not np.isfinite(t).all():
        raise InputError(f"{name}: shape {t.shape}, expected a finite (4, 4) matrix")
    r = t[:3, :3]
    if (np.abs(r.T @ r - np.eye(3)).max() > _UNIT_TOLERANCE or np.linalg.det(r) < 0
            or not np.allclose(t[3], [0, 0, 0, 1])):
        raise InputError(f"{name}: not a rigid transform (rotation part not orthonormal, or "
                         f"last row not [0, 0, 0, 1])")
    return t
