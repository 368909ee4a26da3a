"""Small REAL275 / CAMERA25 images written byte-for-byte in the on-disk format of the field.

They are the fixtures of the NOCS readers, so nothing here uses lightproto: the files are
made with cv2 and pickle exactly as the NOCS distribution and the paper's preprocessing make
them (shared/PAPER_NOTES.md E.1-E.5), with their quirks: the label key ``size`` (singular),
``bboxes`` as (y1, x1, y2, x2) with exclusive ends, 255 = background in ``_mask.png``
(channel 2 of a 3-channel file), the NOCS map stored with z flipped in BGR order, CAMERA's
composite 3-channel depth with 32001 = no depth, REAL's 3-column and CAMERA's 4-column
``_meta.txt``, test labels with numpy ``class_ids`` and ``poses``, train labels with plain
lists and neither ``poses`` nor ``handle_visibility``.
"""

from __future__ import annotations

import os
import pickle
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

__all__ = ["HEIGHT", "WIDTH", "NOCSFileTruth", "write_camera_train", "write_real_test", "write_split_lists"]

#: Size of every fixture image, pixels.
HEIGHT, WIDTH = 48, 64


@dataclass
class NOCSFileTruth:
    """What a reader must return for one fixture image (0-based categories, float64)."""

    prefix: Path
    image: np.ndarray  # (HEIGHT, WIDTH, 3) uint8 RGB
    instance_map: np.ndarray  # (HEIGHT, WIDTH) uint8
    category_ids: np.ndarray  # 0-based
    instance_ids: np.ndarray
    model_names: tuple[str, ...]
    rotations: np.ndarray
    translations: np.ndarray
    scales: np.ndarray
    sizes: np.ndarray
    bboxes: np.ndarray  # (y1, x1, y2, x2), exclusive
    handle_visible: np.ndarray
    nocs: np.ndarray  # (HEIGHT, WIDTH, 3) object coordinates, NaN on background
    depth_m: np.ndarray  # (HEIGHT, WIDTH) metres, 0 = none
    unlabeled_ids: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    unlabeled_category_ids: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))


def _rect(m: np.ndarray, inst: int, y1: int, x1: int, y2: int, x2: int) -> None:
    m[y1:y2, x1:x2] = inst


def _image(rng: np.random.Generator) -> np.ndarray:
    img = rng.integers(0, 256, (HEIGHT, WIDTH, 3), dtype=np.uint8)
    img[0, 0] = (200, 10, 30)  # a pixel whose RGB/BGR readings differ (pins the order)
    return img


def _poses(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    R = Rotation.random(n, random_state=int(rng.integers(1 << 30))).as_matrix().reshape(n, 3, 3)
    t = np.column_stack([rng.uniform(-0.2, 0.2, n), rng.uniform(-0.1, 0.1, n), rng.uniform(0.5, 1.2, n)])
    s = rng.uniform(0.1, 0.4, n)
    size = rng.uniform(0.3, 1.0, (n, 3))
    size /= np.linalg.norm(size, axis=1, keepdims=True)
    return R, t, s, size


def _nocs_for(m: np.ndarray, ids: list[int], rng: np.random.Generator) -> np.ndarray:
    nocs = np.full((HEIGHT, WIDTH, 3), np.nan)
    for i in ids:
        sel = m == i
        nocs[sel] = rng.uniform(-0.5, 0.5, (int(sel.sum()), 3))
    return nocs


def _write_coord(path: Path, nocs: np.ndarray) -> np.ndarray:
    """Store as NOCS does: value + 0.5, z flipped, x 255, RGB -> BGR; background black. Return what is stored."""
    v = np.nan_to_num(nocs + 0.5, nan=0.0)
    v[..., 2] = np.where(np.isnan(nocs[..., 2]), 0.0, 1.0 - v[..., 2])
    rgb = np.rint(v * 255).astype(np.uint8)
    cv2.imwrite(str(path), rgb[..., ::-1].copy())
    # what a correct reader recovers (quantised), NaN kept on background
    back = rgb.astype(np.float64) / 255.0
    back[..., 2] = 1.0 - back[..., 2]
    back -= 0.5
    back[np.isnan(nocs).any(axis=2)] = np.nan
    return back


def _bboxes(m: np.ndarray, ids: list[int]) -> np.ndarray:
    out = []
    for i in ids:
        ys, xs = np.nonzero(m == i)
        out.append([ys.min(), xs.min(), ys.max() + 1, xs.max() + 1] if len(ys) else [0, 0, 0, 0])
    return np.array(out, dtype=np.int32).reshape(-1, 4)


def write_real_test(
    root: str | os.PathLike[str], scene: int = 1, index: int = 0, seed: int = 0, protocol: int = 4
) -> NOCSFileTruth:
    """A REAL275 test image: 3-channel mask (ids in channel 2), uint16 depth, test-style label.

    Instances: 1 = bottle (class 1), 2 = mug (class 6, handle hidden), 5 = camera (class 3)
    labelled but with no pixels in the mask.

    Args:
        root: the dataset root; the image is ``root/real_test/scene_<scene>/<index:04d>``.
        scene: REAL275 scene number.
        index: image number in the scene.
        seed: seed of the pixels, poses and NOCS values.
        protocol: pickle protocol of ``_label.pkl`` (the field has 2 to 4).

    Returns:
        What a correct reader returns for the image (HEIGHT x WIDTH pixels).
    """
    root = Path(root)
    rng = np.random.default_rng(seed)
    prefix = root / "real_test" / f"scene_{scene}" / f"{index:04d}"
    prefix.parent.mkdir(parents=True, exist_ok=True)
    img = _image(rng)
    m = np.full((HEIGHT, WIDTH), 255, np.uint8)
    _rect(m, 1, 5, 4, 20, 18)
    _rect(m, 2, 22, 30, 40, 60)
    ids, classes = [1, 2, 5], [1, 6, 3]
    names = ("bottle_red_stanford_norm", "mug_daniel_norm", "camera_canon_len_norm")
    R, t, s, size = _poses(rng, 3)
    noise = rng.integers(0, 256, (HEIGHT, WIDTH))
    mask3 = np.stack([noise, np.zeros((HEIGHT, WIDTH)), m], axis=2).astype(np.uint8)  # BGR: id in ch 2
    cv2.imwrite(str(prefix) + "_color.png", img[..., ::-1].copy())
    cv2.imwrite(str(prefix) + "_mask.png", mask3)
    nocs = _nocs_for(m, [1, 2], rng)
    stored_nocs = _write_coord(Path(str(prefix) + "_coord.png"), nocs)
    depth_mm = np.where(m != 255, 800, 0).astype(np.uint16)
    depth_mm[0, :5] = (1, 1000, 1234, 65535, 0)
    cv2.imwrite(str(prefix) + "_depth.png", depth_mm)
    meta = "".join(f"{i} {c} {n}\n" for i, c, n in zip(ids, classes, names, strict=True))
    Path(str(prefix) + "_meta.txt").write_text(meta)
    poses = np.zeros((3, 4, 4), np.float32)
    poses[:, :3, :3] = s[:, None, None] * R
    poses[:, :3, 3] = t
    poses[:, 3, 3] = 1
    bboxes = _bboxes(m, ids)
    label = {
        "class_ids": np.array(classes),
        "instance_ids": list(ids),
        "model_list": list(names),
        "bboxes": bboxes,
        "scales": s.astype(np.float32),
        "size": size.astype(np.float32),
        "rotations": R.astype(np.float32),
        "translations": t.astype(np.float32),
        "poses": poses,
        "handle_visibility": np.array([1, 0, 1]),
    }
    Path(str(prefix) + "_label.pkl").write_bytes(pickle.dumps(label, protocol=protocol))
    return NOCSFileTruth(
        prefix=prefix,
        image=img,
        instance_map=m,
        category_ids=np.array(classes) - 1,
        instance_ids=np.array(ids),
        model_names=names,
        rotations=R.astype(np.float32).astype(np.float64),
        translations=t.astype(np.float32).astype(np.float64),
        scales=s.astype(np.float32).astype(np.float64),
        sizes=size.astype(np.float32).astype(np.float64),
        bboxes=bboxes.astype(np.int64),
        handle_visible=np.array([True, False, True]),
        nocs=stored_nocs,
        depth_m=depth_mm.astype(np.float64) / 1000.0,
    )


def write_camera_train(
    root: str | os.PathLike[str], folder: int = 0, index: int = 0, seed: int = 1, protocol: int = 2
) -> NOCSFileTruth:
    """A CAMERA25 train image: 1-channel mask, composite 3-channel depth, 4-column meta, train-style label.

    Map ids: 1 = bowl (class 2, labelled), 2 = distractor (class 0), 3 = can (class 4) that the
    preprocessing dropped (in meta.txt, not in the label), 4 = laptop (class 5, labelled).

    Args:
        root: the dataset root; the image is ``root/train/<folder:05d>/<index:04d>``.
        folder: CAMERA25 folder number.
        index: image number in the folder.
        seed: seed of the pixels, depth, poses and NOCS values.
        protocol: pickle protocol of ``_label.pkl``.

    Returns:
        What a correct reader returns for the image (HEIGHT x WIDTH pixels).
    """
    root = Path(root)
    rng = np.random.default_rng(seed)
    prefix = root / "train" / f"{folder:05d}" / f"{index:04d}"
    prefix.parent.mkdir(parents=True, exist_ok=True)
    img = _image(rng)
    m = np.full((HEIGHT, WIDTH), 255, np.uint8)
    _rect(m, 1, 2, 2, 10, 12)
    _rect(m, 2, 12, 2, 20, 12)
    _rect(m, 3, 30, 40, 44, 50)
    _rect(m, 4, 25, 10, 47, 30)
    cv2.imwrite(str(prefix) + "_color.png", img[..., ::-1].copy())
    cv2.imwrite(str(prefix) + "_mask.png", m)
    nocs = _nocs_for(m, [1, 2, 3, 4], rng)
    stored_nocs = _write_coord(Path(str(prefix) + "_coord.png"), nocs)
    mm = rng.integers(300, 3000, (HEIGHT, WIDTH))
    mm[m == 255] = 32001  # the composite's "no depth"
    comp = np.stack([np.zeros((HEIGHT, WIDTH)), mm // 256, mm % 256], axis=2).astype(np.uint8)  # BGR: ch1*256 + ch2
    cv2.imwrite(str(prefix) + "_depth.png", comp)
    Path(str(prefix) + "_meta.txt").write_text(
        "1 2 02880940 a593e9b9e9d4d3e5\n2 0 03211117 b0c7c1d2ee\n3 4 02946921 c7e4f8aa\n4 5 03642806 d1a2b3c4\n"
    )
    R, t, s, size = _poses(rng, 2)
    label = {  # train style: lists, no poses, no handle_visibility
        "class_ids": [2, 5],
        "instance_ids": [1, 4],
        "model_list": ["a593e9b9e9d4d3e5", "d1a2b3c4"],
        "bboxes": _bboxes(m, [1, 4]),
        "scales": s.astype(np.float32),
        "size": size.astype(np.float32),
        "rotations": R.astype(np.float32),
        "translations": t.astype(np.float32),
    }
    Path(str(prefix) + "_label.pkl").write_bytes(pickle.dumps(label, protocol=protocol))
    depth_m = np.where(mm == 32001, 0, mm).astype(np.float64) / 1000.0
    return NOCSFileTruth(
        prefix=prefix,
        image=img,
        instance_map=m,
        category_ids=np.array([1, 4]),
        instance_ids=np.array([1, 4]),
        model_names=("a593e9b9e9d4d3e5", "d1a2b3c4"),
        rotations=R.astype(np.float32).astype(np.float64),
        translations=t.astype(np.float32).astype(np.float64),
        scales=s.astype(np.float32).astype(np.float64),
        sizes=size.astype(np.float32).astype(np.float64),
        bboxes=_bboxes(m, [1, 4]).astype(np.int64),
        handle_visible=np.array([True, True]),
        nocs=np.where((m == 255)[..., None], np.nan, stored_nocs),
        depth_m=depth_m,
        unlabeled_ids=np.array([2, 3]),
        unlabeled_category_ids=np.array([-1, 3]),
    )


def write_split_lists(
    root: str | os.PathLike[str], entries: dict[str, list[str]], all_entries: dict[str, list[str]] | None = None
) -> None:
    """Write ``<split>_list.txt`` (and ``<split>_list_all.txt``) at the root, as the NOCS preprocessing does.

    Args:
        root: the dataset root.
        entries: split -> image prefixes relative to the root, e.g. ``"real_test/scene_1/0000"``.
        all_entries: split -> prefixes of the ``_list_all.txt`` files (every image, kept or not).
    """
    root = Path(root)
    for split, lines in entries.items():
        (root / f"{split}_list.txt").write_text("\n".join(lines) + "\n")
    for split, lines in (all_entries or {}).items():
        (root / f"{split}_list_all.txt").write_text("\n".join(lines) + "\n")
