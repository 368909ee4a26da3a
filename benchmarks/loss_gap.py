"""Train/unseen loss gap: a model's training loss on images it was trained on and on images it never saw.

    python benchmarks/loss_gap.py --model runs/mbv2c/model.pt \\
        --split seen=/work/data/synth::train --split unseen=/work/data/synth::valphoto [--images 200]

For each ``--split NAME=ROOT::SPLIT`` it evaluates the model's own training objective
(``training.compute_losses`` with the model file's ``train_config``: its targets, caps,
kappa and foreground weights) on the first ``--images`` images of the split, without
augmentation, in eval mode and without gradients, in batches of ``--batch`` images. It
prints, per split, the mean of each loss term and of the total, and then each split's
total minus the first split's: with a seen split first, a positive difference on an
unseen split of the same distribution is the generalisation gap (issue 15: "measure the
change in the train/unseen loss gap" when training on fresh images).

The rows kept under the per-object caps are drawn with a generator seeded per batch, so two
runs of one model print the same numbers on one machine.

Note: an image is "seen" only if the model's training draws reached it; the model file's
``train_config`` (printed) lists its datasets, mixing weights, iterations and batch size,
from which the views per image follow.
"""

from __future__ import annotations

import argparse
import os
import sys

import numpy as np
import torch

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from lightproto.data import NOCSDataset  # noqa: E402
from lightproto.detector.model import load_model  # noqa: E402
from lightproto.features.base import options_from_dict  # noqa: E402
from lightproto.training.config import TrainConfig  # noqa: E402
from lightproto.training.data import annotate, parse_dataset_spec  # noqa: E402
from lightproto.training.objective import compute_losses  # noqa: E402


def _views_per_image(tc: dict, data_dir: str) -> dict[str, float]:
    """Expected training draws of one image of each dataset: iterations x batch x weight / size."""
    specs, weights = tc["data"], tc.get("weights")
    sizes = []
    for spec in specs:
        root, split = parse_dataset_spec(spec)
        sizes.append(len(NOCSDataset(os.path.join(data_dir, root), split)))
    w = np.asarray(sizes if weights is None else weights, dtype=np.float64)
    w = w / w.sum()
    draws = tc["iterations"] * tc["batch_size"]
    return {spec: float(draws * wi / n) for spec, wi, n in zip(specs, w, sizes, strict=True)}


def bank_tensors(bank) -> tuple[torch.nn.Parameter, torch.Tensor, torch.Tensor]:
    """The vertex features, valid slots and vertices of a prototype bank, as the objective takes them."""
    vf = torch.nn.Parameter(torch.from_numpy(np.asarray(bank.features, dtype=np.float32).copy()), requires_grad=False)
    valid = torch.from_numpy(np.asarray(bank.valid).copy())
    verts = torch.from_numpy(np.asarray(bank.vertices_padded, dtype=np.float32).copy())
    return vf, valid, verts


def split_losses(parts, tensors, config: TrainConfig, spec: str, images: int, batch: int) -> dict[str, float]:
    """Mean loss terms of the model's objective over the first ``images`` images of ``spec``."""
    root, split = parse_dataset_spec(spec)
    ds = NOCSDataset(root, split)
    backend, bank = parts.backend, parts.bank
    vf, valid, verts = tensors
    backend.eval()
    sums: dict[str, float] = {}
    n = min(images, len(ds))
    for start in range(0, n, batch):
        annots = [annotate(ds[i], bank, backend.input_size, backend.stride) for i in range(start, min(start + batch, n))]
        rng = np.random.default_rng([config.seed, 29, start])
        with torch.no_grad():
            losses = compute_losses(backend, vf, valid, annots, config, rng, verts)
        for k, v in losses.items():
            sums[k] = sums.get(k, 0.0) + float(v) * len(annots)
    return {k: v / n for k, v in sums.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", required=True, help="a trained model file (its meta holds the train_config)")
    ap.add_argument("--split", action="append", required=True, metavar="NAME=ROOT::SPLIT")
    ap.add_argument("--images", type=int, default=200)
    ap.add_argument("--batch", type=int, default=8)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--data-dir", default=".", help="folder the run's relative dataset roots are relative to")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    parts = load_model(args.model)
    tc = parts.meta.get("train_config")
    if tc is None:
        sys.exit(f"{args.model}: no train_config in the model file's meta")
    config = options_from_dict(TrainConfig, tc, "train_config")
    print(f"model {args.model}: backend {parts.backend.name}, trained {tc['iterations']} it x batch {tc['batch_size']}"
          f" on {tc['data']} (weights {tc.get('weights')}), targets {tc.get('targets')}")
    try:
        views = _views_per_image(tc, args.data_dir)
        print("expected training views per image: " + ", ".join(f"{k} {v:.1f}" for k, v in views.items()))
    except Exception as exc:  # a dataset of the run is not on this machine: the views are unknown
        print(f"expected training views per image: unknown ({exc})")
    rows = []
    tensors = bank_tensors(parts.bank)
    for item in args.split:
        name, _, spec = item.partition("=")
        rows.append((name, spec, split_losses(parts, tensors, config, spec, args.images, args.batch)))
    keys = [k for k in rows[0][2] if k != "loss"] + ["loss"]
    print(f"\n| split | data | images | " + " | ".join(keys) + " | loss - first |")
    print("|---|---|---|" + "---|" * (len(keys) + 1))
    first = rows[0][2]["loss"]
    for name, spec, losses in rows:
        vals = " | ".join(f"{losses.get(k, float('nan')):.3f}" for k in keys)
        print(f"| {name} | {spec} | {args.images} | {vals} | {losses['loss'] - first:+.3f} |")


if __name__ == "__main__":
    main()
