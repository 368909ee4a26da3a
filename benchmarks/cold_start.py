"""Cold start: what a user waits for from ``lightproto detect IMAGE`` to the answer.

    python benchmarks/cold_start.py [--runs 5] [--image PATH] [--threads N]

Every measurement is a fresh interpreter (``sys.executable``), repeated ``--runs`` times
with the kinds interleaved, so that a busy machine slows all of them alike. It prints the
median and the minimum wall time of:

* ``python -c pass``: the interpreter;
* ``python -c "import torch"``: the floor of anything that runs a torch model;
* ``import lightproto`` and ``import lightproto.solvers`` (neither may import torch);
* the in-process breakdown of one detection: interpreter + torch, the lightproto detector
  modules, the model load, the first image (it also imports the solvers) and a second
  image for comparison;
* ``lightproto detect IMAGE`` end to end (JSON to stdout, no overlay), and its ratio to the
  bare ``import torch`` (issue 14's target: at most 1.3).

The default image is the shipped 640x480 SynthNOCS demo image, with a 60 degree field of
view (no guess warning).

Bytecode: ``pip install .`` compiles every module to ``__pycache__/*.pyc`` (pip's default),
so a user's first run finds torch's bytecode and lightproto's alike. These runs import
lightproto from the source tree, where bytecode exists only if something wrote it; with
``PYTHONDONTWRITEBYTECODE`` set nothing does, and every run would compile lightproto's
modules from source (0.3-0.4 s on a 2-core machine) while torch's come precompiled. So by
default (``--bytecode compile``) the benchmark first compiles the package with
:mod:`compileall`, as pip does; ``--bytecode as-is`` measures the tree as it is.
"""

from __future__ import annotations

import argparse
import compileall
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_IMAGE = ROOT / "examples" / "data" / "synthnocs" / "demo" / "00000" / "0000_color.png"

#: Child program of the in-process breakdown; prints one JSON line of seconds since start.
_BREAKDOWN = """
import json, sys, time
t = {"start": time.perf_counter()}
import torch
t["torch"] = time.perf_counter()
from lightproto.detector import Detector
from lightproto.imageio import read_image
from lightproto.types import Camera
t["lightproto"] = time.perf_counter()
det = Detector.load("default", threads=THREADS)
t["model"] = time.perf_counter()
rgb = read_image(sys.argv[1])
cam = Camera.from_fov(rgb.shape[1], rgb.shape[0], 60.0)
det(rgb, cam)
t["first_image"] = time.perf_counter()
det(rgb, cam)
t["second_image"] = time.perf_counter()
print(json.dumps(t))
"""


def _wall(cmd: list[str], env: dict[str, str]) -> float:
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return time.perf_counter() - t0


def _breakdown(image: Path, threads: int, env: dict[str, str]) -> dict[str, float]:
    """Seconds of each in-process stage; ``interpreter_torch`` counts from the process start."""
    code = _BREAKDOWN.replace("THREADS", str(threads))
    t0 = time.perf_counter()
    out = subprocess.run([sys.executable, "-c", code, str(image)], check=True, env=env, capture_output=True, text=True)
    total = time.perf_counter() - t0
    t = json.loads(out.stdout.strip().splitlines()[-1])
    return {
        "interpreter + torch": t["torch"] - t["start"],
        "lightproto modules": t["lightproto"] - t["torch"],
        "model load": t["model"] - t["lightproto"],
        "first image": t["first_image"] - t["model"],
        "second image": t["second_image"] - t["first_image"],
        "process total": total,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--runs", type=int, default=5, help="fresh interpreters per measurement (default 5)")
    parser.add_argument("--image", type=Path, default=DEFAULT_IMAGE, help="image for the detection runs")
    parser.add_argument("--threads", type=int, default=2, help="torch threads of the detector (default 2)")
    parser.add_argument("--bytecode", choices=("compile", "as-is"), default="compile",
                        help="compile: write lightproto's bytecode first, as pip install does (default); "
                             "as-is: measure the source tree as it is")
    args = parser.parse_args()
    if args.bytecode == "compile" and not compileall.compile_dir(str(ROOT / "lightproto"), quiet=1):
        raise SystemExit("cold_start: compileall failed on the lightproto package")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    py = sys.executable
    commands = {
        "python -c pass": [py, "-c", "pass"],
        "import torch": [py, "-c", "import torch"],
        "import lightproto": [py, "-c", "import lightproto"],
        "import lightproto.solvers": [py, "-c", "import lightproto.solvers"],
        "lightproto detect IMAGE": [
            py, "-m", "lightproto.cli", "detect", str(args.image), "--fov", "60", "--threads", str(args.threads),
            "--quiet",
        ],
    }
    walls: dict[str, list[float]] = {k: [] for k in commands}
    stages: dict[str, list[float]] = {}
    for _ in range(args.runs):
        for name, cmd in commands.items():
            walls[name].append(_wall(cmd, env))
        for name, sec in _breakdown(args.image, args.threads, env).items():
            stages.setdefault(name, []).append(sec)
    try:
        load = "load average {:.2f} {:.2f} {:.2f}".format(*os.getloadavg())
    except OSError:
        load = "load average unknown"
    print(f"lightproto cold start, {args.runs} runs each, {args.threads} torch threads, {load}")
    dont_write = "set" if os.environ.get("PYTHONDONTWRITEBYTECODE") else "unset"
    how = "compiled first, as pip install does" if args.bytecode == "compile" else "as found"
    print(f"image {args.image.name}; lightproto bytecode {how} (PYTHONDONTWRITEBYTECODE {dont_write})\n")
    print(f"{'fresh interpreter':<28} {'median s':>9} {'min s':>7}")
    for name, xs in walls.items():
        print(f"{name:<28} {np.median(xs):>9.2f} {min(xs):>7.2f}")
    print(f"\n{'in-process breakdown':<28} {'median s':>9} {'min s':>7}")
    for name, xs in stages.items():
        print(f"{name:<28} {np.median(xs):>9.2f} {min(xs):>7.2f}")
    e2e, torch_only = walls["lightproto detect IMAGE"], walls["import torch"]
    print(f"\nlightproto detect IMAGE / import torch: {np.median(e2e) / np.median(torch_only):.2f}x median, "
          f"{min(e2e) / min(torch_only):.2f}x min (target <= 1.3x)")


if __name__ == "__main__":
    main()
