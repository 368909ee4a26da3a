"""Learning curve of a training run: mean losses per window of iterations, from its ``train.jsonl``.

    python benchmarks/learning_curve.py runs/conv_small/train.jsonl [--window 500]

One logged batch is a noisy estimate of the loss, so this averages every logged line
inside each window. A run continued with ``--resume`` after being stopped repeats the
iterations between its last checkpoint and the stop: the later line of an iteration wins,
as it belongs to the run that carried on. Validation lines are listed after the table.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

COLUMNS = ("loss", "contrast_mean", "contrast_instance", "dice_mean", "dice_instance", "lr")


def read_log(path: Path) -> tuple[dict[int, dict], list[dict]]:
    """``({iteration: last training line}, [validation lines])`` of a ``train.jsonl``."""
    train: dict[int, dict] = {}
    val: list[dict] = []
    for line in path.read_text().splitlines():
        if not line.strip():
            continue
        try:
            rec = json.loads(line)
        except json.JSONDecodeError:  # the half-written last line of a live run
            continue
        if "val" in rec:
            val = [v for v in val if v["iteration"] != rec["iteration"]] + [rec]
        elif "iteration" in rec:
            train[int(rec["iteration"])] = rec
    return train, val


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("log", type=Path, help="train.jsonl of a run")
    parser.add_argument("--window", type=int, default=500, help="iterations per row")
    args = parser.parse_args()
    if args.window < 1:
        parser.error(f"--window must be at least 1, got {args.window}")
    train, val = read_log(args.log)
    if not train:
        raise SystemExit(f"{args.log}: no training lines")
    last = max(train)
    print(f"{args.log}: {len(train)} logged iterations up to {last}; mean per window of {args.window}")
    print("| iterations | lines | " + " | ".join(COLUMNS) + " | wall s |")
    print("|---|---:|" + "---:|" * len(COLUMNS) + "---:|")
    for lo in range(0, last, args.window):
        rows = [train[i] for i in sorted(train) if lo < i <= lo + args.window]
        if not rows:
            continue
        means = [sum(r.get(c, math.nan) for r in rows) / len(rows) for c in COLUMNS]
        cells = [f"{m:.2e}" if c == "lr" else f"{m:.3f}" for c, m in zip(COLUMNS, means, strict=True)]
        wall = rows[-1].get("wall_s", math.nan)
        print(f"| {lo + 1}-{lo + args.window} | {len(rows)} | " + " | ".join(cells) + f" | {wall:.0f} |")
    for rec in val:
        print(f"validation at {rec['iteration']}: {rec['val']}")


if __name__ == "__main__":
    main()
