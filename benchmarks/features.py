"""Forward time, FLOPs and parameter counts of every feature-backend preset at its input size.

Batch 1, ``torch.set_num_threads(2)`` and ``cv2.setNumThreads(2)`` (the target machine:
2 CPU cores), eval mode,
``torch.inference_mode``, a random uint8 image at the preset's input size (so no resize).
The time is the minimum and the median of ``--runs`` forwards after one warm-up; on a
shared machine the minimum is the better estimate of the uncontended time. GFLOPs are
counted by ``torch.utils.flop_counter`` (convolutions, matmuls, attention; 1 multiply-add =
2 FLOPs) and do not depend on load; OpenCV descriptor work (``frozen`` opencv presets) is
not in them.

Usage::

    python benchmarks/features.py                    # all CPU presets
    python benchmarks/features.py --all              # also the GPU-sized ViT presets (slow on a CPU)
    python benchmarks/features.py --only conv:small frozen:opencv --runs 20
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time

import cv2
import numpy as np
import torch
from torch.utils.flop_counter import FlopCounterMode

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from lightproto.features import available_backends, backend_presets, build_backend  # noqa: E402

#: Presets sized for a GPU: only with --all.
HEAVY = {"vit-adapter:paper", "vit-adapter:small", "frozen:dinov2-vitb14", "frozen:dinov2-vits14"}


def _sdpa_flops(q, k, v, *args, out_shape=None, **kwargs) -> int:
    """FLOPs of softmax(q k^T) v (the CPU flash-attention kernel is not in torch's table)."""
    b, h, s_q, d = q
    return 2 * b * h * s_q * k[-2] * d + 2 * b * h * s_q * k[-2] * v[-1]


def _flop_mapping() -> dict:
    ops = []
    for name in ("_scaled_dot_product_flash_attention_for_cpu",):
        op = getattr(torch.ops.aten, name, None)
        if op is not None:
            ops.append(op)
    return {op: _sdpa_flops for op in ops}


def measure(name: str, preset: str, runs: int) -> dict:
    backend = build_backend(name, {"preset": preset}).eval()
    H, W = backend.input_size
    img = np.random.default_rng(0).integers(0, 256, size=(1, H, W, 3), dtype=np.uint8)
    with torch.inference_mode():
        backend(img)  # warm-up
        times = []
        for _ in range(runs):
            t0 = time.perf_counter()
            maps = backend(img)
            times.append(1000.0 * (time.perf_counter() - t0))
        with FlopCounterMode(display=False, custom_mapping=_flop_mapping()) as counter:
            backend(img)
    return {
        "backend": f"{name}:{preset}",
        "input": f"{H}x{W}",
        "output": f"{maps.mean.shape[2]}x{maps.mean.shape[3]}x{maps.mean.shape[1]}",
        "stride": backend.stride,
        "fg": "yes" if backend.has_foreground else "no",
        "params_m": sum(p.numel() for p in backend.parameters()) / 1e6,
        "train_m": sum(p.numel() for p in backend.trainable_parameters()) / 1e6,
        "gflops": counter.get_total_flops() / 1e9,
        "ms_min": min(times),
        "ms_med": statistics.median(times),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=10, help="timed forwards per preset (default 10)")
    parser.add_argument("--heavy-runs", type=int, default=2, help="timed forwards of the GPU-sized presets")
    parser.add_argument("--all", action="store_true", help="include the GPU-sized ViT presets")
    parser.add_argument("--only", nargs="*", help="backend:preset entries to run")
    parser.add_argument("--threads", type=int, default=2, help="torch threads (default 2)")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    cv2.setNumThreads(args.threads)

    todo = [f"{n}:{p}" for n in available_backends() for p in backend_presets(n)]
    if args.only:
        todo = [t for t in todo if t in set(args.only)]
    elif not args.all:
        todo = [t for t in todo if t not in HEAVY]
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, batch 1, eval, inference_mode")
    header = (
        f"{'backend:preset':24s} {'input':>9s} {'output hxwxD':>13s} {'stride':>6s} {'fg':>3s} "
        f"{'params M':>9s} {'train M':>8s} {'GFLOPs':>7s} {'ms min':>8s} {'ms med':>8s}"
    )
    print(header)
    print("-" * len(header))
    for entry in todo:
        name, preset = entry.split(":", 1)
        r = measure(name, preset, args.heavy_runs if entry in HEAVY else args.runs)
        print(
            f"{r['backend']:24s} {r['input']:>9s} {r['output']:>13s} {r['stride']:>6d} {r['fg']:>3s} "
            f"{r['params_m']:>9.2f} {r['train_m']:>8.2f} {r['gflops']:>7.2f} {r['ms_min']:>8.1f} {r['ms_med']:>8.1f}",
            flush=True,
        )


if __name__ == "__main__":
    main()
