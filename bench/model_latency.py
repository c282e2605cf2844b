"""Forward latency of UNIC per missing-modality condition (Table V) and training frames/s.

    python -m bench.model_latency                      # default model, 2 threads
    python -m bench.model_latency --compile            # also torch.compile (≈35 s per condition)
    python -m bench.model_latency --sweep              # latency and training speed of other sizes
    python -m bench.model_latency --onnx-only          # ONNX Runtime and the estimator alone
    python -m bench.model_latency --json out.json

Batch 1, 1,024 points, mean of 100 passes after 20 warm-up passes and at least a quarter second
of them, per condition. The machine is
often shared with other jobs, and interference only ever adds time: every variant is timed in
``--rounds`` interleaved rounds, and the fastest round (the quiet-machine figure) and the median
round are reported, with the ratio of the fastest to the eager baseline's fastest, measured in
the same process. Variants:

- ``eager``: the model in eval mode under ``torch.no_grad``, every encoder run and the missing
  modality's tokens replaced by the mask token (the training-time code path);
- ``inference_mode``: the same under ``torch.inference_mode``;
- ``skip``: the encoders of the missing modalities not run at all (same output);
- ``concat_head``: ``skip`` with the head's first layer on ``concat(g, xyz)`` (B, M, D + 3), as
  the paper draws it, instead of ``W_g g + W_x xyz``;
- ``trace``: ``skip`` traced by TorchScript and frozen (the inference API's ``trace`` backend,
  numpy in);
- ``onnxruntime``: the model exported by ``torch.export`` to ONNX, in ONNX Runtime with
  ``present`` an input and the point encoder's cells computed before it by the compiled
  kernel (the inference API's ``onnx`` backend, its default on the CPU; one intra-op thread
  at batch 1, whatever ``--threads`` says);
- ``onnxruntime_2t``: the same in a session of two intra-op threads
  (``ContactEstimator(..., threads=2)``);
- ``estimator``: ``ContactEstimator.predict`` end to end on an already sampled cloud (input
  checks, numpy in and out, the patch), default backend;
- ``compile`` (with ``--compile``): ``torch.compile`` of ``skip`` (inductor, C++ codegen).

Every variant's map equals eager's to 1e-5 (checked before timing).

Weights are random (latency does not depend on them); ``--checkpoint`` times a trained model.
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import time
from collections.abc import Callable

import torch
import torch.nn.functional as F

from bench.common import machine as common_machine
from bench.common import run_main, write_json
from store.modalities import contract_shapes
from store.schema import CONDITIONS, NUM_POINTS
from unic.config import METHODS, TrainConfig, method_model
from unic.data import Batch
from unic.heads import SamplingHead
from unic.infer import ContactEstimator, Skipping
from unic.layers import Normalize
from unic.model import UNIC, ModelConfig
from unic.train import make_optimizer, train_step

SHAPES = contract_shapes()
SWEEP = {
    "w32-t4": {"width": 32, "tokens": 4, "tactile_width": 16, "pointnet": (32, 64),
               "head_hidden": (32, 32), "state_hidden": 32},
    "w64-t4": {"tokens": 4},
    "w64-t8": {"tokens": 8},
    "w64-t16 (default)": {},
    "w64-t32": {"tokens": 32},
    "w64-t16-pn32": {"pointnet": (32, 64), "head_hidden": (32, 32)},
    "w96-t16": {"width": 96, "pointnet": (64, 128), "head_hidden": (96, 96)},
}


def machine() -> str:
    """The common machine line, plus torch's thread count and the load while measuring."""
    return (f"{common_machine()}; torch {torch.__version__}, {torch.get_num_threads()} "
            f"threads, load average {os.getloadavg()[0]:.2f}")


def frame(batch: int = 1, seed: int = 0,
          shapes: dict[str, tuple[int, ...]] = SHAPES) -> dict[str, torch.Tensor]:
    """A random batch of frames of the per-frame ``shapes`` (a trained model's own table),
    modality -> (B, *shape)."""
    g = torch.Generator().manual_seed(seed)
    q = torch.randn(batch, 4, generator=g)
    return {"points": torch.rand(batch, *shapes["points"], generator=g) * 0.4 + 0.3,
            "rotation": q / q.norm(dim=1, keepdim=True),
            "wrench": torch.randn(batch, 6, generator=g),
            "tactile": torch.randn(batch, *shapes["tactile"], generator=g) * 0.2}


class ConcatHead(SamplingHead):
    """The head's first layer on the broadcast concatenation, for comparison only."""

    def forward(self, g: torch.Tensor, xyz: torch.Tensor, norm: Normalize) -> torch.Tensor:
        """The affordance (B, M) in [-1, 1] of the points ``xyz`` (B, M, 3) from the global
        feature ``g`` (B, D), as :class:`SamplingHead` computes it, but with its first layer
        applied to ``g`` repeated beside every point (``norm`` unused)."""
        weight = torch.cat([self.global_in.weight, self.point_in.weight], 1)  # (H, D + 3)
        x = torch.cat([g[:, None].expand(-1, xyz.shape[1], -1), xyz], -1)  # (B, M, D + 3)
        h = F.linear(x, weight, self.global_in.bias)  # (B, M, H)
        return self.mlp(F.relu(h)).squeeze(-1).clamp(-1.0, 1.0)  # (B, M)


def mean_ms(fn: Callable[[], object], passes: int, warmup: int = 20,
            settle_s: float = 0.25) -> float:
    """Mean ms of ``passes`` calls of ``fn`` after at least ``warmup`` calls and ``settle_s``
    seconds of them: torch's OpenMP threads spin for a while after an eager pass and take the
    second core from the variant timed next (ONNX Runtime's two threads: 1.11 against 0.78 ms)."""
    start, done = time.perf_counter(), 0
    while done < warmup or time.perf_counter() - start < settle_s:
        fn()
        done += 1
    tic = time.perf_counter()
    for _ in range(passes):
        fn()
    return (time.perf_counter() - tic) / passes * 1e3


def variants(model: UNIC, removed: tuple[str, ...], compile_: bool
             ) -> dict[str, Callable[[], object]]:
    """Name -> one batch-1 forward pass of ``model`` (a call each) on one random frame without
    the modalities ``removed``:

    - ``eager``: the model's forward under ``torch.no_grad``, every encoder run and the
      removed modalities masked (the reference);
    - ``inference_mode``: the same under ``torch.inference_mode``;
    - ``skip``: ``unic.infer.Skipping``, the removed modalities' encoders not run;
    - ``concat_head``: the model with :class:`ConcatHead`, the head's first layer on the
      broadcast concatenation (the equal form the split layer replaced, docs/model.md);
    - ``trace``, ``onnxruntime``, ``onnxruntime_2t``: the inference API's forward passes of
      the TorchScript backend and of ONNX Runtime on one and two threads;
    - ``estimator``: ``ContactEstimator.predict`` of the ONNX backend (the API's default on
      the CPU) on the frame's arrays, from NumPy in to the map out;
    - ``compile`` (with ``compile_``): ``torch.compile`` of ``skip``.

    Every variant but ``inference_mode`` and ``estimator`` is checked once against
    ``eager``'s map: an ``AssertionError`` where it differs by 1e-5 or more anywhere (a faster
    variant must compute the same map).
    """
    shapes = {**SHAPES, **model.shapes}
    x = {k: v for k, v in frame(shapes=shapes).items() if k in model.cfg.modalities}
    present = {k: torch.full((1,), k not in removed) for k in x}
    concat = UNIC(model.cfg, shapes).eval()
    concat.load_state_dict(model.state_dict())
    concat.head.__class__ = ConcatHead
    skipping = Skipping(model, removed)
    args = (*(x[k] for k in skipping.used), torch.ones(1, len(skipping.used), dtype=torch.bool))
    given = {k: v.numpy() for k, v in x.items() if k not in removed}  # (1, ...) arrays
    est = ContactEstimator(model, backend="onnx")  # the API's default on the CPU
    runners = {"trace": ContactEstimator(model, backend="trace")._runner(removed),
               "onnx": est._runner(removed),  # the inference API's forward passes
               "onnx_2t": ContactEstimator(model, backend="onnx", threads=2)._runner(removed)}
    one = {k: v[0] for k, v in given.items()}

    def no_grad(f: Callable[[], object]) -> Callable[[], object]:
        def run() -> object:
            with torch.no_grad():
                return f()
        return run

    def inference(f: Callable[[], object]) -> Callable[[], object]:
        def run() -> object:
            with torch.inference_mode():
                return f()
        return run

    out = {
        "eager": no_grad(lambda: model(x, present)),
        "inference_mode": inference(lambda: model(x, present)),
        "skip": inference(lambda: skipping(*args)),
        "concat_head": inference(lambda: concat(x, present, skip=removed)),
        "trace": inference(lambda: runners["trace"](given, 1)),
        "onnxruntime": inference(lambda: runners["onnx"](given, 1)),
        "onnxruntime_2t": inference(lambda: runners["onnx_2t"](given, 1)),
        "estimator": lambda: est.predict(**one, sampled=True),
    }
    if compile_:
        compiled = torch.compile(skipping.eval())
        with torch.inference_mode():
            compiled(*args)
        out["compile"] = inference(lambda: compiled(*args))
    with torch.inference_mode():
        ref = model(x, present)
        for name in ("skip", "concat_head", "trace", "onnxruntime", "onnxruntime_2t", "compile"):
            if name in out:
                err = (out[name]() - ref).abs().max().item()
                assert err < 1e-5, f"{name} differs from eager by {err}"
    return out


def latency(model: UNIC, passes: int, rounds: int, compile_: bool,
            only: tuple[str, ...] = ()) -> list[dict]:
    """Rows of the fastest and median round per condition and variant (``only`` these, if
    given; the ratio to eager is None when eager is not timed). Each round times every
    condition's variants, so a spell of interference falls on all of them alike."""
    fns = {(cond.name, k): f for cond in CONDITIONS
           for k, f in variants(model, cond.removed, compile_).items() if not only or k in only}
    times: dict[tuple[str, str], list[float]] = {key: [] for key in fns}
    for _ in range(rounds):
        for key, fn in fns.items():
            times[key].append(mean_ms(fn, passes))
    rows = []
    for (cond, name), ts in times.items():
        base = min(times[cond, "eager"]) if (cond, "eager") in times else None
        rows.append({"condition": cond, "variant": name, "mean_ms": min(ts),
                     "median_round_ms": statistics.median(ts),
                     "ratio": min(ts) / base if base else None})
    return rows


def train_speed(cfg: ModelConfig, batch: int, steps: int, rounds: int = 3) -> float:
    """Training frames/s (fastest of ``rounds`` windows of ``steps`` steps) of training's own
    step (``unic.train.train_step``: augmentation, loss, backward, clipping, AdamW) with the
    default training config, on random frames."""
    torch.manual_seed(0)
    train = TrainConfig()
    model = UNIC(cfg, SHAPES).train()
    optimizer = make_optimizer(model, train)
    inputs = {k: v for k, v in frame(batch).items() if k in cfg.modalities}
    present = {k: torch.ones(batch, dtype=torch.bool) for k in inputs}
    labels = torch.rand(batch, NUM_POINTS) * 2 - 1
    targets = {"targets": torch.rand(batch, cfg.regression_points, 3) * 0.4 + 0.3}
    masking, moving = torch.Generator().manual_seed(0), torch.Generator().manual_seed(1)

    def step() -> None:  # train_step replaces the moved clouds in its own (shallow) copies
        train_step(model, Batch(dict(inputs), present, labels, dict(targets)), train,
                   optimizer, masking, moving)

    for _ in range(3):
        step()
    best = math.inf
    for _ in range(rounds):
        tic = time.perf_counter()
        for _ in range(steps):
            step()
        best = min(best, time.perf_counter() - tic)
    return batch * steps / best


def main() -> None:
    """Command line: time every variant and condition, training and sizes; print the figures."""
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--passes", type=int, default=100)
    p.add_argument("--rounds", type=int, default=10)
    p.add_argument("--batch", type=int, default=32, help="training batch size")
    p.add_argument("--steps", type=int, default=20, help="training steps timed")
    p.add_argument("--checkpoint", help="time this trained model instead of random weights")
    p.add_argument("--compile", action="store_true", help="also time torch.compile")
    p.add_argument("--onnx-only", action="store_true",
                   help="time only ONNX Runtime (1 and 2 threads) and the estimator: no torch "
                        "pass runs between them, as in a program that only runs the model")
    p.add_argument("--sweep", action="store_true", help="also time other model sizes")
    p.add_argument("--json", help="write the figures to this file")
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)  # the random weights; latency does not depend on them
    print(machine())
    model = (ContactEstimator.load(args.checkpoint, warm_up=False).model if args.checkpoint
             else UNIC(ModelConfig(), SHAPES)).eval()
    print(f"model: {sum(p.numel() for p in model.parameters()):,} parameters, "
          f"{model.cfg}")
    only = ("onnxruntime", "onnxruntime_2t", "estimator") if args.onnx_only else ()
    rows = latency(model, args.passes, args.rounds, args.compile, only)
    names = list(dict.fromkeys(r["variant"] for r in rows))
    print(f"\nbatch-1 forward latency, ms (ratio to eager): fastest of {args.rounds} rounds "
          f"of {args.passes} passes [median round]")
    print(f"{'condition':<18}" + "".join(f"{n:>18}" for n in names))
    for cond in CONDITIONS:
        cells = {r["variant"]: r for r in rows if r["condition"] == cond.name}
        print(f"{cond.name:<18}" + "".join(
            f"{cells[n]['mean_ms']:>10.3f} " + (f"({cells[n]['ratio']:.2f})"
                                                 if cells[n]["ratio"] else "      ")
            for n in names))
        print(f"{'':<18}" + "".join(f"{'[' + format(cells[n]['median_round_ms'], '.3f') + ']':>18}"
                                    for n in names))
    speed = {} if args.onnx_only else {
        m: train_speed(method_model(TrainConfig(), m), args.batch, args.steps) for m in METHODS}
    if speed:
        print(f"\ntraining frames/s (batch {args.batch}): "
              + ", ".join(f"{m} {v:.0f}" for m, v in speed.items()))
    sweep = []
    if args.sweep:
        print("\nmodel sizes: eager/ONNX Runtime batch-1 latency (all modalities), training fr/s")
        for name, over in SWEEP.items():
            cfg = ModelConfig(**over)
            m = UNIC(cfg, SHAPES).eval()
            fns = variants(m, (), False)
            eager = min(mean_ms(fns["eager"], args.passes) for _ in range(args.rounds))
            fast = min(mean_ms(fns["onnxruntime"], args.passes) for _ in range(args.rounds))
            fps = train_speed(cfg, args.batch, args.steps)
            params = sum(q.numel() for q in m.parameters())
            sweep.append({"size": name, "params": params, "eager_ms": eager, "fast_ms": fast,
                          "train_fps": fps})
            print(f"  {name:<18} {params:>8,} params  eager {eager:.3f} ms  "
                  f"onnxruntime {fast:.3f} ms  train {fps:.0f} fr/s")
    print(f"\n{machine()}")
    if args.json:
        write_json(args.json, {"machine": machine(), "latency": rows, "train_fps": speed,
                               "sweep": sweep})


if __name__ == "__main__":
    run_main(main)
