"""``lightproto train``: train a feature backend and the prototype vertex features."""

from __future__ import annotations

import argparse
import json

HELP = "train a model on NOCS-format data (REAL275, CAMERA25, SynthNOCS)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Arguments of ``lightproto train``."""
    p.add_argument("--data", nargs="+", required=True, metavar="ROOT[::SPLIT]",
                   help="training datasets, e.g. data/synth::train data/REAL275::real_train")
    p.add_argument("--weights", nargs="+", type=float, default=None,
                   help="sampling weight per dataset (default: by size); the paper's mix is 1 real : 3 synthetic")
    p.add_argument("--out", required=True, help="output folder (train.jsonl, checkpoint.pt, model.pt)")
    p.add_argument("--backend", default="conv", help="feature backend: conv, frozen, mobilenet, vit-adapter")
    p.add_argument("--backend-config", default="{}", help="backend configuration as JSON (default: its default preset)")
    p.add_argument("--iterations", type=int, default=10000)
    p.add_argument("--batch-size", type=int, default=8)
    p.add_argument("--lr", type=float, default=1e-4)
    p.add_argument("--eta-min", type=float, default=1e-7)
    p.add_argument("--warmup", type=int, default=500)
    p.add_argument("--weight-decay", type=float, default=0.05)
    p.add_argument("--pretrained-lr-scale", type=float, default=1.0, metavar="F",
                   help="factor in (0, 1] on the learning rate of the backend's pretrained weights that train "
                   "(a mobilenet trunk's finetune_blocks), beside a decoder trained from scratch")
    p.add_argument("--schedule", default="cosine", choices=["cosine", "one-cycle"],
                   help="learning-rate schedule: linear warm-up + cosine (official) or one-cycle; both anneal to "
                   "--eta-min at --iterations, and --resume continues the same curve")
    p.add_argument("--targets", default="vertices", choices=["vertices", "cells-hard", "cells-soft"],
                   help="contrastive targets: visible vertices (paper) or every cell owned by one object, towards "
                   "its nearest vertex (hard) or a Gaussian over vertices (soft)")
    p.add_argument("--soft-sigma", type=float, default=0.05, help="cells-soft Gaussian sigma, fraction of the diagonal")
    p.add_argument("--max-vertices", type=int, default=256, help="visible vertices sampled per object (0 = all)")
    p.add_argument("--max-cells", type=int, default=256, help="owned cells sampled per object, cell targets (0 = all)")
    p.add_argument("--fg-bce-weight", type=float, default=0.0,
                   help="weight of a per-cell BCE on the foreground maps beside the dice loss (0 = paper); use it "
                   "with object-free images (synth --negatives), on which the dice gradient vanishes")
    p.add_argument("--n-vertices", type=int, default=1000, help="prototype vertices per category (paper 1000)")
    p.add_argument("--no-augment", action="store_true", help="switch the photometric augmentation off")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=None, help="torch threads")
    p.add_argument("--workers", type=int, default=1, help="data-loading worker processes")
    p.add_argument("--log-every", type=int, default=20)
    p.add_argument("--checkpoint-every", type=int, default=500)
    p.add_argument("--val-data", default=None, metavar="ROOT[::SPLIT]", help="validation dataset")
    p.add_argument("--val-every", type=int, default=0, help="iterations between validations (0 = at the end)")
    p.add_argument("--val-images", type=int, default=50)
    p.add_argument("--resume", action="store_true", help="continue from OUT/checkpoint.pt")
    p.add_argument("--init-from", default=None, metavar="MODEL",
                   help="start from a model's weights and vertex features (a shipped model's name, such as "
                   "'default', or a model file path): fine-tuning")
    p.add_argument("--init-trainable", default=None, metavar="JSON",
                   help="with --init-from: change what trains in the model's backend, e.g. "
                   "'{\"finetune_blocks\": 6}' to fine-tune the last six trunk entries of a mobilenet model")
    p.add_argument("--device", default="cpu", metavar="DEVICE",
                   help="where the step runs: cpu (default), cuda or cuda:N; the files written hold CPU tensors, "
                   "and --resume may change it")
    p.add_argument("--amp", action="store_true",
                   help="bfloat16 autocast of the backend's forward pass (meant for --device cuda; losses in float32)")
    p.add_argument("--max-minutes", type=float, default=None, metavar="M",
                   help="stop (checkpoint + model written) once training has taken M minutes of wall time; the "
                   "schedule stays planned for --iterations, so size those to finish first")
    p.add_argument("--stop-at", type=int, default=None, metavar="N",
                   help="stop after iteration N of the schedule (checkpoint + model written); "
                   "continue later with --resume")


def run(args: argparse.Namespace) -> int:
    """Train and print the model file's path."""
    from ..errors import InputError
    from ..training import TrainConfig, train

    try:
        backend_config = json.loads(args.backend_config)
    except json.JSONDecodeError as exc:
        raise InputError(f"--backend-config must be JSON, got {args.backend_config!r}: {exc}") from None
    try:
        init_trainable = {} if args.init_trainable is None else json.loads(args.init_trainable)
    except json.JSONDecodeError as exc:
        raise InputError(f"--init-trainable must be JSON, got {args.init_trainable!r}: {exc}") from None
    config = TrainConfig(
        data=tuple(args.data),
        weights=None if args.weights is None else tuple(args.weights),
        backend=args.backend,
        backend_config=backend_config,
        iterations=args.iterations,
        batch_size=args.batch_size,
        lr=args.lr,
        eta_min=args.eta_min,
        warmup=args.warmup,
        weight_decay=args.weight_decay,
        pretrained_lr_scale=args.pretrained_lr_scale,
        max_vertices_per_object=args.max_vertices or None,
        targets=args.targets,
        soft_sigma=args.soft_sigma,
        max_cells_per_object=args.max_cells or None,
        fg_bce_weight=args.fg_bce_weight,
        schedule=args.schedule,
        n_vertices=args.n_vertices,
        augment=not args.no_augment,
        seed=args.seed,
        threads=args.threads,
        workers=args.workers,
        log_every=args.log_every,
        checkpoint_every=args.checkpoint_every,
        val_data=args.val_data,
        val_every=args.val_every,
        val_images=args.val_images,
        init_from=args.init_from,
        init_trainable=init_trainable,
        device=args.device,
        amp=args.amp,
        max_wall_s=None if args.max_minutes is None else 60.0 * args.max_minutes,
    )
    path = train(config, args.out, resume=args.resume, stop_at=args.stop_at)
    print(path)
    return 0
