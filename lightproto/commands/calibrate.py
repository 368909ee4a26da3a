"""``lightproto calibrate``: a model's similarity threshold t2 and its calibrated scores.

Two steps, each optional, on validation data (never the test split, never the project's
real test photos):

1. ``--data ROOT --split S``: choose t2 by a detection metric on a validation split; with
   ``--choose-refinement``, then also choose per category by the same metric how its poses
   are finished: the 9D refinement, the same with the aspect of its first stage kept, or the
   6D pose (``refine_categories``, ``refine_fixed_aspect``).
2. ``--score-data ROOT::SPLIT ...``: fit the map from a detection's raw evidence to the
   probability that it is right (:mod:`lightproto.calibration`) on validation images with
   objects and object-free ones, report its reliability out of fold (two folds by image),
   and set the model's ``min_score`` (default 0.5: drop what is more probably wrong).

``--set KEY=VALUE`` options (as in ``lightproto detect``) apply to both steps and are written
into the calibrated file's inference defaults, so that the scores are fitted on the
detections the model will make with them (e.g. ``--set refine_points=mean``).
"""

from __future__ import annotations

import argparse
import json
import logging
import sys

from . import add_model_argument, add_option_argument, detector_overrides

HELP = "calibrate a model's similarity threshold t2 and its scores on validation data; write the calibrated model"

log = logging.getLogger(__name__)

DEFAULT_THRESHOLDS = "0.2,0.25,0.3,0.35,0.4,0.5,0.6,0.7"


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Arguments of ``lightproto calibrate``."""
    add_model_argument(p)
    p.add_argument("--data", metavar="DIR", help="NOCS-format dataset holding the validation split for t2")
    p.add_argument("--split", help="subset folder of --data holding validation images (e.g. val); "
                   "never the test split")
    p.add_argument("--images", type=int, default=40, help="validation images used (default 40)")
    p.add_argument("--thresholds", default=DEFAULT_THRESHOLDS, metavar="T,T,...",
                   help=f"candidate t2 values (default {DEFAULT_THRESHOLDS})")
    p.add_argument("--metric", default="10deg0.5d", choices=("NIoU25", "NIoU50", "5deg0.2d", "10deg0.5d"),
                   help="metric to maximise (UniDP, scale-agnostic 6-class mean; default 10deg0.5d)")
    p.add_argument("--choose-refinement", action="store_true",
                   help="with --data: also choose, per category, the 9D refinement, the 9D refinement with its "
                   "first stage's aspect kept, or the 6D pose, by --metric on the same images "
                   "(writes refine_categories and refine_fixed_aspect)")
    p.add_argument("--score-data", nargs="+", default=None, metavar="ROOT::SPLIT",
                   help="datasets for the score calibration: validation images with objects and object-free ones, "
                   "e.g. data/synth::valphoto data/synth::negval")
    p.add_argument("--score-images", type=int, default=300, help="images per --score-data dataset (default 300)")
    p.add_argument("--min-score", type=float, default=0.5,
                   help="the calibrated model's min_score (default 0.5: drop what is more probably wrong)")
    p.add_argument("--reliability", metavar="PNG", help="write the out-of-fold reliability diagram here")
    p.add_argument("--out", required=True, metavar="FILE", help="the calibrated model file to write")
    p.add_argument("--threads", type=int, default=None, help="torch threads")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_option_argument(p)


def _parse_thresholds(text: str) -> tuple[float, ...]:
    from ..errors import InputError

    try:
        ts = tuple(float(x) for x in text.split(",") if x.strip())
    except ValueError:
        ts = ()
    if not ts or not all(-1.0 <= t <= 1.0 for t in ts):
        raise InputError(f"--thresholds must be comma-separated numbers in [-1, 1], got {text!r}")
    return ts


def run(args: argparse.Namespace) -> int:
    """Calibrate t2 and/or the scores, print the tables, write the calibrated model."""
    from ..detector import Detector
    from ..detector.model import model_path
    from ..errors import InputError
    from ..modelfile import load_model_file, save_model_file

    if args.data is None and args.score_data is None:
        raise InputError("calibrate needs --data/--split (t2), --score-data (scores), or both")
    if (args.data is None) != (args.split is None):
        raise InputError("--data and --split go together")
    if args.choose_refinement and args.data is None:
        raise InputError("--choose-refinement needs --data/--split")
    if args.images < 1 or args.score_images < 1:
        raise InputError(f"--images and --score-images must be at least 1, got {args.images}, {args.score_images}")
    if not 0.0 <= args.min_score <= 1.0:
        raise InputError(f"--min-score must be in [0, 1], got {args.min_score}")
    settings = detector_overrides(args.options)  # written into the file; threads are not
    if "threads" in settings:
        raise InputError("--set threads: use --threads (a model file never stores a thread count)")
    overrides = {} if args.threads is None else {"threads": args.threads}
    detector = Detector.load(args.model, **settings, **overrides)
    mf = load_model_file(model_path(args.model))
    mf.inference.update({k: list(v) if isinstance(v, tuple) else v for k, v in settings.items()})
    summary: dict[str, object] = {"model": str(args.out), **settings}
    if args.data is not None:
        best, table, images = _calibrate_threshold(detector, args)
        mf.inference["similarity_threshold"] = best
        mf.inference["instance_similarity_threshold"] = best
        mf.meta["calibration"] = {
            "data": str(args.data), "split": args.split, "images": images,
            "metric": args.metric, "table": {str(t): row for t, row in table.items()}, "chosen": best,
        }
        detector = detector.with_options(similarity_threshold=best, instance_similarity_threshold=best)
        summary["similarity_threshold"] = best
    if args.choose_refinement:
        choice, rtable, images = _choose_refinement(detector, args)
        refined = [c for c in detector.categories if choice[c] != "6d"]
        fixed = [c for c in detector.categories if choice[c] == "9d-rt"]
        if not refined:  # the 6D pose wins everywhere: no refinement at all
            mf.inference["refine"] = False
        elif detector.options.refine is None:  # the file had it off; the choice turns it on
            mf.inference["refine"] = True
        mf.inference["refine_categories"] = None if len(refined) in (0, len(detector.categories)) else refined
        mf.inference["refine_fixed_aspect"] = fixed or None
        mf.meta["refinement_choice"] = {
            "data": str(args.data), "split": args.split, "images": images, "metric": args.metric,
            "table": rtable, "choice": choice,
        }
        keys = ("refine", "refine_categories", "refine_fixed_aspect")
        detector = detector.with_options(**{k: mf.inference[k] for k in keys if k in mf.inference})
        summary["refinement"] = choice
    if args.score_data is not None:
        calibration = _calibrate_scores(detector, args)
        mf.meta["score_calibration"] = calibration.to_dict()
        mf.inference["min_score"] = float(args.min_score)
        summary["min_score"] = float(args.min_score)
    save_model_file(args.out, mf)
    print(json.dumps(summary), file=sys.stderr)
    return 0


def _warn_if_test(data: str, split: str) -> None:
    from pathlib import Path

    if any("test" in part.lower() for part in (*Path(data).parts, split)):
        log.warning("calibrating on %s::%s: what is chosen on test images inflates their test numbers", data, split)


def _calibrate_threshold(detector, args: argparse.Namespace) -> tuple[float, dict, int]:
    """Step 1: t2 by the chosen metric; prints the table, returns the choice, the table, the images used."""
    from ..data import NOCSDataset
    from ..evaluation import calibrate_similarity

    thresholds = _parse_thresholds(args.thresholds)
    _warn_if_test(args.data, args.split)
    dataset = NOCSDataset(args.data, split=args.split)
    best, table = calibrate_similarity(detector, dataset, thresholds, metric=args.metric, limit=args.images,
                                       progress=not args.no_progress)
    names = list(next(iter(table.values())))
    print(f"{'t2':>6}" + "".join(f"{n:>11}" for n in names))
    for t, row in table.items():
        mark = "  <- chosen" if t == best else ""
        print(f"{t:>6.2f}" + "".join(f"{row[n]:>11.1f}" for n in names) + mark)
    return best, table, min(args.images, len(dataset))


def _choose_refinement(detector, args: argparse.Namespace) -> tuple[dict[str, str], dict, int]:
    """Step 1b: per category, the 9D refinement, the same with the aspect fixed, or the 6D pose; prints the table."""
    from ..data import NOCSDataset
    from ..evaluation import REFINEMENT_MODES, calibrate_refinement

    dataset = NOCSDataset(args.data, split=args.split)
    choice, table = calibrate_refinement(detector, dataset, metric=args.metric, limit=args.images,
                                         progress=not args.no_progress)
    names = {"9d": "9D", "9d-rt": "9D R,t only", "6d": "6D"}
    print(f"\n{args.metric} per category:")
    print(f"{'category':<10}" + "".join(f"{names[m]:>14}" for m in REFINEMENT_MODES) + "  chosen")
    for c, row in table.items():
        print(f"{c:<10}" + "".join(f"{row[m]:>14.1f}" for m in REFINEMENT_MODES) + f"  {names[choice[c]]}")
    return choice, table, min(args.images, len(dataset))


def _calibrate_scores(detector, args: argparse.Namespace):
    """Step 2: fit P(right), print its out-of-fold reliability and what min_score keeps."""
    import numpy as np

    from ..calibration import expected_calibration_error, fit_score_calibration, reliability_table
    from ..data import NOCSDataset
    from ..errors import InputError
    from ..evaluation import collect_score_evidence
    from ..training.data import parse_dataset_spec

    datasets = []
    for spec in args.score_data:
        root, split = parse_dataset_spec(spec)
        _warn_if_test(root, split or "")
        datasets.append(NOCSDataset(root, split=split))
    ev = collect_score_evidence(detector, datasets, limit=args.score_images, progress=not args.no_progress)
    n, n_right = len(ev.right), int(ev.right.sum())
    print(f"\nscore calibration: {ev.num_images} images ({ev.num_object_free} object-free), {n} detections, "
          f"{n_right} right (category right and NIoU >= 0.25)")
    cats = list(ev.categories)
    # Out of fold: fit on the even images, predict the odd ones, and the reverse.
    oof = np.full(n, np.nan)
    for fold in (0, 1):
        test = ev.image_ids % 2 == fold
        train = ~test
        try:
            cal = fit_score_calibration(ev.raw_scores[train], ev.num_inliers[train],
                                        [c for c, m in zip(cats, train, strict=True) if m], ev.right[train],
                                        detector.categories)
        except InputError as exc:  # too few right or wrong detections in this fold
            log.warning("fold %d left out of the reliability table: %s", fold, exc)
            continue
        oof[test] = cal.probabilities(ev.raw_scores[test], ev.num_inliers[test],
                                      [c for c, m in zip(cats, test, strict=True) if m])
    scored = np.isfinite(oof)
    rows = reliability_table(oof[scored], ev.right[scored])
    ece = expected_calibration_error(oof[scored], ev.right[scored])
    brier = float(np.mean((oof[scored] - ev.right[scored]) ** 2)) if scored.any() else float("nan")
    print(f"out-of-fold reliability ({int(scored.sum())} detections; ECE {ece:.3f}, Brier {brier:.3f}; raw scores: ECE "
          f"{expected_calibration_error(ev.raw_scores, ev.right):.3f}):")
    print(f"{'bin':>11} {'count':>6} {'predicted':>10} {'observed':>9}")
    for r in rows:
        print(f"{r['low']:.1f} - {r['high']:.1f} {int(r['count']):>6} {r['mean_probability']:>10.3f} "
              f"{r['observed']:>9.3f}")
    keep = scored & (oof >= args.min_score)
    on_free = ev.object_free[ev.image_ids]
    print(f"min_score {args.min_score:.2f} out of fold: keeps {int((keep & ev.right).sum())} of {n_right} right "
          f"detections and {int((keep & ~ev.right).sum())} of {n - n_right} wrong ones; object-free images: "
          f"{int(on_free.sum())} detections before, {int((keep & on_free).sum())} after")
    final = fit_score_calibration(
        ev.raw_scores, ev.num_inliers, cats, ev.right, detector.categories, min_score=args.min_score,
        meta={"data": list(args.score_data), "images": ev.num_images, "object_free_images": ev.num_object_free,
              "detections": n, "right": n_right, "oof_ece": ece, "oof_brier": brier,
              "reliability": rows},
    )
    if args.reliability:
        import cv2

        from .._io import atomic_write_bytes
        from ..viz import draw_reliability_diagram

        picture = draw_reliability_diagram(rows, title=f"out of fold, {n} detections, ECE {ece:.3f}")
        ok, png = cv2.imencode(".png", picture[:, :, ::-1])
        if not ok:
            raise OSError(f"could not encode {args.reliability}")
        atomic_write_bytes(args.reliability, png.tobytes())
        print(f"reliability diagram: {args.reliability}")
    return final
