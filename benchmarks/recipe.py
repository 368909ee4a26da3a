"""The training recipe, measured: the cost of one step, and variants trained for the same CPU time.

Two commands::

    # CPU seconds per training step of each step variant, measured interleaved in one process
    python benchmarks/recipe.py step --data data/synth::train [--batch 8 --size 288x384 --preset small --rounds 6]

    # train each recipe variant for the same CPU time, evaluate all on the same validation images
    python benchmarks/recipe.py table --data data/synth::train --val data/synth::val \\
        --cpu-seconds 600 --val-images 200 [--variants vertices cells-hard cells-soft] [--out runs/recipe]

``step`` times ``compute_losses`` + backward + the AdamW step on one fixed batch for: the
previous vertex rows (one ``grid_sample`` per object, :func:`legacy_compute_losses`), the
batched gather (the library's path), the same with BatchNorm, and the cell targets. The
variants take turns round by round, so that the load of a shared machine falls on all
alike; the table gives the median CPU seconds (``time.process_time``) per step.

``table`` trains each variant from scratch with ``lightproto.training.train`` for a fixed
budget of CPU seconds of this process (``--cpu-seconds``; iterations = the budget divided
by the variant's own measured step cost, so each variant gets the same CPU time; the
schedule is planned for exactly those iterations and anneals to ``eta_min`` at its end),
then evaluates every model on the same first ``--val-images`` validation images:

* per cell (mean branch, at the model's map size, against the rasterized ground truth of
  the paper's occlusion rule): **fg IoU** of the foreground map at t1 = 0.5 against the
  prototype silhouettes; **right cat.**: share of owned cells whose best vertex (over all
  categories) is of the owning object's category; **med. 3D**: median distance between
  that vertex and the cell's true prototype point, over owned cells of the right
  category, as a fraction of the box diagonal; **inliers**: share of the cells passed to
  the solver (foreground >= t1 and similarity >= t2) that lie on an object of the matched
  category with a 3D error under 0.1 of the diagonal ("-" when no cell reaches t2);
  **to solver**: those cells per image;
* detection: NIoU25 / NIoU50 / 10deg0.5d (UniDP protocol, scale-agnostic 6-class mean)
  at the similarity threshold t2 that maximises 10deg0.5d on these same images
  (``lightproto.evaluation.calibrate_similarity``; the same choice for every variant).

A variant whose ``OUT/<variant>/result.json`` exists is not trained again, so variants can
run as parallel processes (one ``--variants`` each) and a last call with all of them prints
the table.

Run it with one torch thread and ``nice`` on a shared machine (``OMP_NUM_THREADS=1
OMP_WAIT_POLICY=PASSIVE nice -n 15``); the budget is CPU time of this process, so the
load of other processes changes the wall time, not the comparison.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import statistics
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from lightproto.training import TrainConfig, annotate, compute_losses, parse_dataset_spec, train
from lightproto.training.data import open_datasets
from lightproto.training.loop import param_groups
from lightproto.training.losses import dice_loss, sample_at_cells, vertex_contrastive_loss

#: Variants of ``table``: name -> TrainConfig overrides.
RECIPES: dict[str, dict[str, Any]] = {
    "vertices": {"targets": "vertices"},
    "cells-hard": {"targets": "cells-hard"},
    "cells-soft": {"targets": "cells-soft"},
}

#: 3D error under which a cell counts as an inlier, as a fraction of the box diagonal.
INLIER_3D = 0.1


def dense_vertex_contrastive_loss(pixel_features: torch.Tensor, category_ids: torch.Tensor, vertex_ids: torch.Tensor,
                                  vertex_features: torch.Tensor, valid: torch.Tensor, kappa: float) -> torch.Tensor:
    """The contrastive loss as computed before the blocked loss: all (N, C * V) logits at once."""
    C, V, D = vertex_features.shape
    memory = torch.nn.functional.normalize(vertex_features, dim=-1).reshape(C * V, D)
    logits = (kappa * (pixel_features @ memory.T)).masked_fill(~valid.reshape(1, C * V), float("-inf"))
    return torch.nn.functional.cross_entropy(logits, category_ids * V + vertex_ids)


def legacy_compute_losses(backend: Any, vertex_features: torch.nn.Parameter, valid: torch.Tensor, batch: Sequence[Any],
                          config: TrainConfig, rng: np.random.Generator, blocked: bool = False
                          ) -> dict[str, torch.Tensor]:
    """The vertex-target losses as computed before this recipe: one ``grid_sample`` per object, dense logits.

    Kept here as the baseline of ``step`` (and as a reference: it draws the same rows from
    ``rng`` as the library's ``compute_losses``, so both give the same loss). ``blocked``
    uses the library's blocked loss on the same rows.
    """
    loss_fn = vertex_contrastive_loss if blocked else dense_vertex_contrastive_loss
    images = torch.from_numpy(np.stack([a.image for a in batch]))
    fm = backend(images)
    out: dict[str, torch.Tensor] = {}
    for branch, maps in (("mean", fm.mean), ("instance", fm.instance)):
        fs, cs, vs = [], [], []
        for b, a in enumerate(batch):
            cells = a.mean_cells if branch == "mean" else a.instance_cells
            vis = a.mean_visible if branch == "mean" else a.instance_visible
            for o in range(len(a.category_ids)):
                vid = np.flatnonzero(vis[o])
                if vid.size == 0:
                    continue
                limit = config.max_vertices_per_object
                if limit is not None and vid.size > limit:
                    vid = np.sort(rng.choice(vid, size=limit, replace=False))
                fs.append(sample_at_cells(maps[b], torch.from_numpy(cells[o, vid])))
                cs.append(torch.full((vid.size,), int(a.category_ids[o]), dtype=torch.int64))
                vs.append(torch.from_numpy(vid.astype(np.int64)))
        out[f"contrast_{branch}"] = loss_fn(torch.cat(fs), torch.cat(cs), torch.cat(vs), vertex_features, valid,
                                            config.kappa)
    loss = 0.5 * (out["contrast_mean"] + out["contrast_instance"])
    gm = torch.from_numpy(np.stack([a.mean_fg for a in batch]))
    gi = torch.from_numpy(np.stack([a.instance_fg for a in batch]))
    out["dice_mean"] = dice_loss(fm.fg_mean, gm)
    out["dice_instance"] = dice_loss(fm.fg_instance, gi)
    out["loss"] = loss + config.mask_weight * 0.5 * (out["dice_mean"] + out["dice_instance"])
    return out


def _parse_size(text: str) -> tuple[int, int]:
    h, w = (int(v) for v in text.lower().split("x"))
    return h, w


# ---------------------------------------------------------------------------------------------
# step


def _step_setup(data: str, preset: str, size: tuple[int, int], norm: str, batch_size: int) -> dict[str, Any]:
    from lightproto.features import build_backend
    from lightproto.prototypes import PrototypeBank

    backend = build_backend("conv", {"preset": preset, "input_size": list(size), "norm": norm}).train()
    bank = PrototypeBank.default(feature_dim=backend.feature_dim, seed=0, n_vertices=1000)
    vf = torch.nn.Parameter(torch.from_numpy(np.asarray(bank.features, np.float32).copy()))
    config = TrainConfig(data=(data,))
    opt = torch.optim.AdamW(param_groups(backend, vf, config.weight_decay), lr=1e-4)
    return {"backend": backend, "bank": bank, "vf": vf, "opt": opt,
            "valid": torch.from_numpy(np.asarray(bank.valid).copy()),
            "vertices": torch.from_numpy(np.asarray(bank.vertices_padded, np.float32).copy())}


def _batch(data: str, bank: Any, size: tuple[int, int], stride: int, batch_size: int) -> list[Any]:
    ds = open_datasets([data])[0]
    return [annotate(ds[i], bank, size, stride) for i in range(batch_size)]


def _one_step(s: dict[str, Any], batch: list[Any], config: TrainConfig, path: str) -> float:
    """CPU seconds of one step; ``path``: "before" (grid_sample + dense logits), "blocked" (grid_sample +
    blocked loss, i.e. the batched gather alone left out) or "library" (``compute_losses``)."""
    t0 = time.process_time()
    rng = np.random.default_rng(0)
    args = (s["backend"], s["vf"], s["valid"], batch, config, rng)
    if path == "library":
        losses = compute_losses(*args, s["vertices"])
    else:
        losses = legacy_compute_losses(*args, blocked=path == "blocked")
    s["opt"].zero_grad(set_to_none=True)
    losses["loss"].backward()
    s["opt"].step()
    return time.process_time() - t0


def run_step(args: argparse.Namespace) -> None:
    """Print the median CPU seconds per step of each step variant (interleaved rounds)."""
    size = _parse_size(args.size)
    setups = {norm: _step_setup(args.data, args.preset, size, norm, args.batch) for norm in ("group", "batch")}
    stride = setups["group"]["backend"].stride
    batch = _batch(args.data, setups["group"]["bank"], size, stride, args.batch)
    base = TrainConfig(data=(args.data,))
    hard, soft = dataclasses.replace(base, targets="cells-hard"), dataclasses.replace(base, targets="cells-soft")
    variants = {
        "before: grid_sample per object, dense logits, GroupNorm": ("group", base, "before"),
        "grid_sample per object, blocked loss, GroupNorm": ("group", base, "blocked"),
        "batched gather, blocked loss, GroupNorm (now)": ("group", base, "library"),
        "batched gather, blocked loss, BatchNorm": ("batch", base, "library"),
        "cells-hard (256 per object), GroupNorm": ("group", hard, "library"),
        "cells-soft (256 per object), GroupNorm": ("group", soft, "library"),
        "cells-hard (all cells), GroupNorm": ("group", dataclasses.replace(hard, max_cells_per_object=None), "library"),
    }
    times: dict[str, list[float]] = {k: [] for k in variants}
    for r in range(args.rounds + 1):  # round 0 warms up every variant (allocator, caches)
        for name, (norm, config, path) in variants.items():
            t = _one_step(setups[norm], batch, config, path)
            if r > 0:
                times[name].append(t)
    first = statistics.median(next(iter(times.values())))
    print(f"step: batch {args.batch}, {size[0]}x{size[1]}, conv {args.preset}, {torch.get_num_threads()} thread(s), "
          f"median of {args.rounds} interleaved rounds (CPU s = time.process_time)")
    print("| variant | CPU s / step | min | speed-up |")
    print("|---|---:|---:|---:|")
    for name, ts in times.items():
        med = statistics.median(ts)
        print(f"| {name} | {med:.2f} | {min(ts):.2f} | {first / med:.2f}x |")


# ---------------------------------------------------------------------------------------------
# table


def recipe_config(args: argparse.Namespace, variant: str, iterations: int) -> TrainConfig:
    """The training configuration of one variant: the shared recipe plus the variant's overrides."""
    size = _parse_size(args.size)
    return TrainConfig(
        data=tuple(args.data), backend="conv",
        backend_config={"preset": args.preset, "input_size": list(size), "norm": args.norm},
        iterations=iterations, batch_size=args.batch, lr=args.lr, eta_min=args.lr * 1e-3,
        warmup=max(1, round(args.warmup_fraction * iterations)), schedule=args.schedule,
        n_vertices=args.n_vertices, seed=args.seed, threads=1, workers=0,
        log_every=max(1, iterations // 20), checkpoint_every=iterations, **RECIPES[variant],
    )


def _cpu_train(config: TrainConfig, out: Path) -> tuple[Path, float]:
    t0 = time.process_time()
    path = train(config, out, progress=False)
    return path, time.process_time() - t0


def step_cost(config: TrainConfig, steps: int = 20) -> float:
    """Median CPU seconds of a training step of ``config`` (annotation, augmentation, forward, backward, AdamW).

    Measured on the run's own first batches, after one warm-up step; the median is robust to
    the odd slow step of a shared machine. Five steps were too few: in session 12 they put the
    vertex loss at 1.29 CPU s per step where its run then took 1.61, so it trained 28 % longer
    than its budget; twenty steps read 1.68 and 1.17 for a run's 1.61 and 1.17.
    """
    from lightproto.data.augment import PhotometricAugment
    from lightproto.features import build_backend
    from lightproto.prototypes import PrototypeBank
    from lightproto.training import AnnotatedImages, MixSampler

    backend = build_backend(config.backend, config.backend_config).train()
    bank = PrototypeBank.default(feature_dim=backend.feature_dim, seed=config.seed, n_vertices=config.n_vertices)
    vf = torch.nn.Parameter(torch.from_numpy(np.asarray(bank.features, np.float32).copy()))
    valid = torch.from_numpy(np.asarray(bank.valid).copy())
    verts = torch.from_numpy(np.asarray(bank.vertices_padded, np.float32).copy())
    opt = torch.optim.AdamW(param_groups(backend, vf, config.weight_decay), lr=config.lr)
    datasets = open_datasets(config.data)
    data = AnnotatedImages(datasets, bank, backend.input_size, backend.stride,
                           PhotometricAugment() if config.augment else None, config.seed)
    keys = list(MixSampler([len(d) for d in datasets], config.weights, config.seed, 0, (steps + 1) * config.batch_size))
    times = []
    for k in range(steps + 1):
        t0 = time.process_time()
        batch = [data[key] for key in keys[k * config.batch_size : (k + 1) * config.batch_size]]
        losses = compute_losses(backend, vf, valid, batch, config, np.random.default_rng(k), verts)
        opt.zero_grad(set_to_none=True)
        losses["loss"].backward()
        opt.step()
        times.append(time.process_time() - t0)
    return statistics.median(times[1:])


def planned_iterations(args: argparse.Namespace, variant: str) -> tuple[int, float]:
    """Iterations of a variant that fit ``--cpu-seconds``, from its measured step cost."""
    per_step = step_cost(recipe_config(args, variant, 1))
    return max(1, int(args.cpu_seconds / per_step)), per_step


def cell_metrics(detector: Any, dataset: Any, n: int, t2: float) -> dict[str, float]:
    """Per-cell numbers of a model on the first ``n`` images: fg IoU, right cat., med. 3D, inliers (see above)."""
    from lightproto.matching import nearest_vertices

    bank, backend = detector.bank, detector.backend
    vf = torch.from_numpy(np.array(bank.features, np.float32))
    valid = torch.from_numpy(np.array(bank.valid))
    verts = np.asarray(bank.vertices_padded)
    inter = union = owned = right = passed = inliers = 0
    errors: list[np.ndarray] = []
    for k in range(n):
        sample = dataset[k]
        a = annotate(sample, bank, backend.input_size, backend.stride)
        fm = detector.features(sample.image)
        h, w = a.mean_fg.shape
        feats = fm.mean[0].reshape(fm.mean.shape[1], -1).T.contiguous()
        score, cat, vert = (x.numpy() for x in nearest_vertices(feats, vf, valid))
        fg = fm.fg_mean[0].reshape(-1).numpy() >= 0.5 if fm.fg_mean is not None else np.ones(h * w, bool)
        gt_fg = a.mean_fg.reshape(-1) > 0
        inter += int((fg & gt_fg).sum())
        union += int((fg | gt_fg).sum())
        t = a.mean_targets
        gt_cat = np.full(h * w, -1)
        gt_cat[t.flat_index] = a.category_ids[t.object_index]
        err = np.full(h * w, np.inf)
        ok = gt_cat[t.flat_index] == cat[t.flat_index]
        cells = t.flat_index[ok]
        err[cells] = np.linalg.norm(verts[cat[cells], vert[cells]] - t.points[ok], axis=1)
        owned += t.flat_index.size
        right += int(ok.sum())
        errors.append(err[cells])
        sent = fg & (score >= t2)
        passed += int(sent.sum())
        inliers += int((sent & (err < INLIER_3D)).sum())
    all_err = np.concatenate(errors) if errors else np.zeros(0)
    return {
        "fg IoU": 100.0 * inter / max(union, 1),
        "right cat.": 100.0 * right / max(owned, 1),
        "med. 3D": float(np.median(all_err)) if all_err.size else float("nan"),
        "inliers": 100.0 * inliers / passed if passed else float("nan"),  # undefined: no cell reaches t2
        "cells to solver": passed / max(n, 1),
    }


def evaluate_model(path: Path, val: str, n: int) -> dict[str, float]:
    """Per-cell numbers and NIoU25 / NIoU50 / 10deg0.5d at the best t2 on the first ``n`` validation images."""
    from lightproto.data import NOCSDataset
    from lightproto.detector import Detector
    from lightproto.evaluation import calibrate_similarity
    from lightproto.training import VAL_THRESHOLDS

    detector = Detector.load(path)
    root, split = parse_dataset_spec(val)
    dataset = NOCSDataset(root, split=split)
    n = min(n, len(dataset))
    best, table = calibrate_similarity(detector, dataset, VAL_THRESHOLDS, limit=n, progress=False)
    cells = cell_metrics(detector, dataset, n, best)
    return {**cells, "t2": best, **{k: table[best][k] for k in ("NIoU25", "NIoU50", "10deg0.5d")}}


TABLE_COLUMNS = ("fg IoU", "right cat.", "med. 3D", "inliers", "cells to solver", "t2", "NIoU25", "NIoU50",
                 "10deg0.5d")


def _format(column: str, value: float) -> str:
    if value != value:  # NaN: undefined
        return "-"
    return f"{value:.3f}" if column == "med. 3D" else f"{value:.2f}" if column == "t2" else f"{value:.1f}"


def run_table(args: argparse.Namespace) -> None:
    """Train each variant for ``--cpu-seconds`` CPU seconds, evaluate each, print one table."""
    out = Path(args.out)
    results = {}
    for variant in args.variants:
        vdir = out / variant
        done = vdir / "result.json"
        if done.is_file():  # measured by an earlier (or a parallel) call: variants can run as separate processes
            results[variant] = json.loads(done.read_text())
            continue
        iterations, per_step = planned_iterations(args, variant)
        config = recipe_config(args, variant, iterations)
        model, cpu = _cpu_train(config, vdir / "run")
        row = {"iterations": iterations, "CPU s / it": per_step, "train CPU s": cpu,
               **evaluate_model(model, args.val, args.val_images)}
        results[variant] = row
        done.write_text(json.dumps(row, indent=1))
        print(f"{variant}: {json.dumps(row)}", flush=True)
    print(f"recipe: conv {args.preset} {args.size} ({args.norm} norm), batch {args.batch}, {args.schedule} to "
          f"eta_min = lr/1000 (peak {args.lr:g}, warm-up {args.warmup_fraction:.0%}), ~{args.cpu_seconds:.0f} CPU s "
          f"per variant; {args.val_images} validation images of {args.val}")
    print("| variant | iterations | CPU s / it | train CPU s | " + " | ".join(TABLE_COLUMNS) + " |")
    print("|---|---:|---:|---:|" + "---:|" * len(TABLE_COLUMNS))
    for variant, row in results.items():
        cells = [_format(c, row[c]) for c in TABLE_COLUMNS]
        print(f"| {variant} | {row['iterations']} | {row['CPU s / it']:.2f} | {row['train CPU s']:.0f} | "
              + " | ".join(cells) + " |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("step", help="CPU seconds per step of each step variant")
    p.add_argument("--data", required=True, metavar="ROOT[::SPLIT]")
    p.add_argument("--batch", type=int, default=8)
    p.add_argument("--size", default="288x384", help="HxW input size")
    p.add_argument("--preset", default="small")
    p.add_argument("--rounds", type=int, default=6)
    p.set_defaults(run=run_step)
    p = sub.add_parser("table", help="train each variant for the same CPU time and evaluate all")
    p.add_argument("--data", nargs="+", required=True, metavar="ROOT[::SPLIT]")
    p.add_argument("--val", required=True, metavar="ROOT[::SPLIT]", help="validation dataset")
    p.add_argument("--cpu-seconds", type=float, default=600.0, help="training CPU seconds per variant")
    p.add_argument("--val-images", type=int, default=200)
    p.add_argument("--variants", nargs="+", default=list(RECIPES), choices=list(RECIPES))
    p.add_argument("--out", default="runs/recipe", help="folder of the runs (one per variant)")
    p.add_argument("--preset", default="tiny")
    p.add_argument("--size", default="192x256", help="HxW input size")
    p.add_argument("--norm", default="group", choices=["group", "batch"])
    p.add_argument("--batch", type=int, default=8)
    p.add_argument("--lr", type=float, default=2e-3, help="peak learning rate")
    p.add_argument("--schedule", default="one-cycle", choices=["cosine", "one-cycle"])
    p.add_argument("--warmup-fraction", type=float, default=0.1)
    p.add_argument("--n-vertices", type=int, default=1000)
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(run=run_table)
    args = parser.parse_args()
    args.run(args)


if __name__ == "__main__":
    main()
