"""MediaPipe Objectron beside lightproto on the same real photos.

Objectron (``mediapipe==0.10.14``, Apache-2.0) finds cups, cameras, chairs and shoes with a 3D box
from one RGB image; it is what a phone developer would pick instead. This script runs both on
the photos that ship with scikit-image and scikit-learn (lightproto's real-photo test images: the
coffee mug, the camera, and five photos without any of the six categories) and prints, per photo,
what each one found: category, lightproto's score, and the 2D box around the projected 3D box.

Objectron runs in its own virtual environment (its wheel brings ``opencv-contrib-python``, which
would replace lightproto's headless OpenCV); this script, run with lightproto's Python, calls that
environment's Python for the Objectron part. The mediapipe wheels do not contain the model files
and try to download them at first use; ``--install-models`` copies them from the npm package
instead (the 3D models are plain files there, the 2D detector is packed; see
``tools/convert_mediapipe_ssd.py``).

Setup, once::

    python3 -m venv /work/venv-objectron
    /work/venv-objectron/bin/pip install mediapipe==0.10.14 "numpy<2"
    npm pack @mediapipe/objectron@0.4.1675468480
    python benchmarks/peer_objectron.py --objectron-python /work/venv-objectron/bin/python \\
        --install-models mediapipe-objectron-0.4.1675468480.tgz

Run::

    python benchmarks/peer_objectron.py --objectron-python /work/venv-objectron/bin/python [--model default]
"""

from __future__ import annotations

import argparse
import io
import json
import os
import subprocess
import sys
import tarfile
import tempfile
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tools"))

from lightproto import Camera  # noqa: E402
from lightproto.geometry import box_corners, project_camera_points, transform_points  # noqa: E402

#: Objectron's models and the lightproto category each corresponds to (None: not one of the six).
OBJECTRON_MODELS = {"Cup": "mug", "Camera": "camera", "Chair": None, "Shoe": None}
_3D_MODELS = ("cup", "camera", "chair", "sneakers")

#: Runs in the Objectron environment: argv[1] = JSON list of image paths; prints JSON results.
_CHILD = r"""
import json, sys
import cv2, numpy as np
import mediapipe as mp
paths = json.loads(sys.argv[1])
models = json.loads(sys.argv[2])
out = {p: [] for p in paths}
for name in models:
    with mp.solutions.objectron.Objectron(static_image_mode=True, max_num_objects=5,
                                          min_detection_confidence=0.5, model_name=name) as o:
        for p in paths:
            img = cv2.cvtColor(cv2.imread(p), cv2.COLOR_BGR2RGB)
            h, w = img.shape[:2]
            for d in o.process(img).detected_objects or []:
                uv = np.array([[l.x * w, l.y * h] for l in d.landmarks_2d.landmark])
                out[p].append({"model": name, "box": [*uv.min(0).tolist(), *uv.max(0).tolist()]})
print(json.dumps(out))
"""


def photos() -> dict[str, np.ndarray]:
    """The real photos as (H, W, 3) uint8 RGB: the mug, the camera and five negatives."""
    from skimage import data
    from sklearn.datasets import load_sample_image

    out = {name: getattr(data, name)() for name in ("coffee", "camera", "astronaut", "chelsea", "rocket")}
    out["camera"] = np.repeat(out["camera"][..., None], 3, axis=2)  # a grey photo
    for name in ("china.jpg", "flower.jpg"):
        out[name.split(".")[0]] = load_sample_image(name)
    return {k: np.ascontiguousarray(v[..., :3]) for k, v in out.items()}


def install_models(tarball: Path, python: str) -> None:
    """Copy Objectron's five model files from the npm tarball into the Objectron environment's mediapipe."""
    from convert_mediapipe_ssd import MODEL_NAME, extract_tflite

    root = subprocess.run(
        [python, "-c", "import mediapipe, os; print(os.path.dirname(mediapipe.__file__))"],
        check=True, capture_output=True, text=True,
    ).stdout.strip()  # fmt: skip
    target = Path(root) / "modules" / "objectron"
    model, _ = extract_tflite(tarball)  # sha256s of the tarball and the model checked
    (target / MODEL_NAME).write_bytes(model)
    with tarfile.open(fileobj=io.BytesIO(tarball.read_bytes()), mode="r:gz") as tar:
        for name in _3D_MODELS:
            member = tar.extractfile(f"package/object_detection_3d_{name}.tflite")
            if member is None:
                raise SystemExit(f"{tarball} has no object_detection_3d_{name}.tflite")
            (target / f"object_detection_3d_{name}.tflite").write_bytes(member.read())
    print(f"installed the Objectron models into {target}")


def run_objectron(paths: list[str], python: str) -> dict[str, list[dict]]:
    """Objectron's detections per image path, from the Objectron environment."""
    res = subprocess.run(
        [python, "-c", _CHILD, json.dumps(paths), json.dumps(list(OBJECTRON_MODELS))],
        capture_output=True, text=True, env={**os.environ, "GLOG_minloglevel": "2"},
    )  # fmt: skip
    if res.returncode != 0:
        raise SystemExit(f"Objectron failed:\n{res.stderr[-3000:]}")
    return json.loads(res.stdout.strip().splitlines()[-1])


def lightproto_boxes(image: np.ndarray, detector: object, fov: float) -> list[dict]:
    """lightproto's detections: category, score and the bounds of the projected 3D box (pixels)."""
    h, w = image.shape[:2]
    camera = Camera.from_fov(w, h, fov)
    out = []
    for d in detector(image, camera):  # type: ignore[operator]
        corners = transform_points(box_corners(d.size), d.rotation, d.translation)
        uv, front = project_camera_points(corners, camera.K, min_depth=1e-6)
        box = [*uv[front].min(0).tolist(), *uv[front].max(0).tolist()] if front.any() else [0.0] * 4
        out.append({"category": d.category, "score": float(d.score), "box": box})
    return out


def _fmt_box(b: list[float], w: int, h: int) -> str:
    x0, y0, x1, y1 = np.clip(b, 0, [w, h, w, h])
    return f"[{x0:4.0f} {y0:4.0f} {x1:4.0f} {y1:4.0f}]"


def main() -> int:
    """Command-line entry point."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--objectron-python", required=True, help="python of an environment with mediapipe==0.10.14")
    p.add_argument("--install-models", type=Path, metavar="TARBALL", help="npm tarball of @mediapipe/objectron")
    p.add_argument("--model", default="default", help="lightproto model file (default: the shipped one)")
    p.add_argument("--fov", type=float, default=60.0, help="horizontal field of view of the guessed camera (deg)")
    args = p.parse_args()
    if args.install_models:
        install_models(args.install_models, args.objectron_python)

    from lightproto import Detector

    detector = Detector.load(args.model)
    images = photos()
    with tempfile.TemporaryDirectory() as tmp:
        paths = {}
        for name, img in images.items():
            paths[name] = str(Path(tmp) / f"{name}.png")
            cv2.imwrite(paths[name], cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
        peer = run_objectron(list(paths.values()), args.objectron_python)
    print(f"lightproto model {args.model!r} vs Objectron (mediapipe 0.10.14), camera from a {args.fov:g} deg FOV")
    print(f"{'photo':10s} {'':10s} {'found':>28s}  box [x0 y0 x1 y1] px")
    totals = {"lightproto": 0, "objectron": 0}
    for name, img in images.items():
        h, w = img.shape[:2]
        ours = lightproto_boxes(img, detector, args.fov)
        theirs = peer[paths[name]]
        totals["lightproto"] += len(ours) if name not in ("coffee", "camera") else 0
        totals["objectron"] += len(theirs) if name not in ("coffee", "camera") else 0
        rows = [("lightproto", f"{d['category']} {d['score']:.2f}", d["box"]) for d in ours]
        rows += [("objectron", f"{d['model']} ({OBJECTRON_MODELS[d['model']] or '-'})", d["box"]) for d in theirs]
        if not rows:
            print(f"{name:10s} {'both':10s} {'nothing':>28s}")
        for who, what, box in rows:
            print(f"{name:10s} {who:10s} {what:>28s}  {_fmt_box(box, w, h)}")
    print(f"detections on the 5 photos without any target: lightproto {totals['lightproto']}, "
          f"Objectron {totals['objectron']}")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
