"""Writing SynthNOCS datasets in the NOCS layout, in parallel and resumably; on-the-fly samples.

Layout: ``OUT/<split>/<index // 10 : 05d>/<index % 10 : 04d>_{color,mask,coord,depth}.png``,
``_meta.txt`` and ``_label.pkl`` (ten images per folder, like CAMERA25), written by
:func:`lightproto.data.nocs.write_sample`, which writes ``_label.pkl`` last, so an image
is complete exactly when its label exists. ``OUT/<split>_list.txt`` lists the complete
images; it is written before the first image is started, rewritten every 10 s and at the
end, and never lists an image before its label exists, so that a killed run leaves nothing
half-written for :class:`lightproto.data.NOCSDataset` to read (with a list file it does
not walk the folders). ``OUT/<split>/camera.json`` holds the intrinsics (read by
:class:`lightproto.data.NOCSDataset`) and ``OUT/<split>/synth_config.json`` records the
seed and the options, so that resuming with other options is refused instead of mixing
two datasets.
"""

from __future__ import annotations

import json
import logging
import os
import time
from collections.abc import Callable, Iterator
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np

from ..._io import atomic_write_text
from ...errors import InputError, describe
from ...validation import check_range
from ..nocs import NOCSSample, bboxes_from_instance_map, is_complete, write_camera_file, write_sample
from .config import SynthConfig
from .domain import library_for
from .generator import SynthScene, render_scene, split_key

__all__ = ["scene_prefix", "write_scene", "generate", "GenerateReport", "SynthDataset", "to_nocs_sample"]

log = logging.getLogger(__name__)

#: Images per folder (as CAMERA25).
IMAGES_PER_FOLDER = 10
_CONFIG_FILE = "synth_config.json"
#: Seconds between rewrites of the list file during a run (it is also written first and last).
_LIST_EVERY_S = 10.0


def scene_prefix(out_dir: str | os.PathLike[str], split: str, index: int) -> Path:
    """The file prefix of image ``index`` of ``split``: ``OUT/split/00000/0003`` for index 3.

    Example:
        >>> scene_prefix("OUT", "train", 123).as_posix()
        'OUT/train/00012/0003'
    """
    split_key(split)
    check_range("index", index, 0, None, integer=True)
    i = int(index)
    return Path(out_dir) / split / f"{i // IMAGES_PER_FOLDER:05d}" / f"{i % IMAGES_PER_FOLDER:04d}"


def write_scene(prefix: str | os.PathLike[str], scene: SynthScene) -> None:
    """Write a scene in the NOCS layout (through :func:`lightproto.data.nocs.write_sample`).

    Labelled targets go to ``_label.pkl``; distractors and too-small targets are listed
    in ``_meta.txt`` with class 0 (the reader makes them ignore regions).

    Args:
        prefix: e.g. ``OUT/train/00000/0003``.
        scene: the :class:`SynthScene`.

    Raises:
        InputError: if ``scene`` is not a SynthScene or the prefix is bad.
        DataError: if a file cannot be written.
    """
    if not isinstance(scene, SynthScene):
        raise InputError(f"scene must be a SynthScene, got {describe(scene)}")
    t = scene.targets
    u = scene.unlabelled
    write_sample(
        prefix,
        image=scene.image,
        instance_map=scene.instance_map,
        category_ids=np.array([i.category_id for i in t], dtype=np.int64),
        instance_ids=np.array([i.instance_id for i in t], dtype=np.int64),
        model_names=[i.model_name for i in t],
        rotations=np.array([i.rotation for i in t]).reshape(-1, 3, 3),
        translations=np.array([i.translation for i in t]).reshape(-1, 3),
        scales=np.array([i.scale for i in t]),
        sizes=np.array([i.size for i in t]).reshape(-1, 3),
        handle_visible=np.array([i.handle_visible for i in t], dtype=bool),
        nocs=scene.nocs,
        depth=_depth_mm(scene.depth),
        distractor_ids=np.array([i.instance_id for i in u], dtype=np.int64),
        distractor_models=[i.model_name for i in u],
    )


def _depth_mm(depth: np.ndarray) -> np.ndarray:
    """Float metres -> REAL-style uint16 millimetres (rounded, clipped to the uint16 range)."""
    mm = np.clip(depth * np.float32(1000.0) + np.float32(0.5), 0.0, 65535.0)
    return mm.astype(np.uint16)


def to_nocs_sample(scene: SynthScene) -> NOCSSample:
    """The scene as the :class:`lightproto.data.nocs.NOCSSample` that reading its files would give.

    Depth and NOCS are the exact float values (the files quantise them to 1 mm and 1/255).

    Example:
        >>> s = render_scene(SynthConfig(width=64, height=48, objects=(1, 1)), "val", 0, 0)
        >>> to_nocs_sample(s).image.shape
        (48, 64, 3)
    """
    if not isinstance(scene, SynthScene):
        raise InputError(f"scene must be a SynthScene, got {describe(scene)}")
    t = scene.targets
    u = scene.unlabelled
    ids = np.array([i.instance_id for i in t], dtype=np.int64)
    uids = np.array([i.instance_id for i in u], dtype=np.int64)
    imap = scene.instance_map
    nocs = scene.nocs.astype(np.float64)
    return NOCSSample(
        image=scene.image,
        camera=scene.camera,
        path=f"synth:{scene.split}/s{scene.seed}/{scene.index}",
        category_ids=np.array([i.category_id for i in t], dtype=np.int64),
        instance_ids=ids,
        model_names=tuple(i.model_name for i in t),
        rotations=np.array([i.rotation for i in t]).reshape(-1, 3, 3),
        translations=np.array([i.translation for i in t]).reshape(-1, 3),
        scales=np.array([i.scale for i in t], dtype=np.float64),
        sizes=np.array([i.size for i in t]).reshape(-1, 3),
        masks=imap[None] == ids[:, None, None].astype(np.uint8),
        handle_visible=np.array([i.handle_visible for i in t], dtype=bool),
        bboxes=bboxes_from_instance_map(imap, ids),
        ignore_mask=np.isin(imap, uids.astype(np.uint8)),
        unlabeled_ids=uids,
        unlabeled_category_ids=np.full(len(uids), -1, dtype=np.int64),
        depth=scene.depth.astype(np.float64),
        nocs=nocs,
    )


class SynthDataset:
    """SynthNOCS rendered on the fly: ``ds[i]`` is image ``i`` of the split as a NOCSSample.

    A drop-in for :class:`lightproto.data.NOCSDataset` in a training loop (it is a plain
    sequence, so a torch DataLoader with workers parallelises it); ``ds.scene(i)`` gives
    the full :class:`SynthScene`. Item ``i`` equals the files ``generate`` writes for it.

    Args:
        length: number of images (>= 0).
        split: the stream name.
        seed: dataset seed (>= 0).
        config: the :class:`SynthConfig` (None = defaults).

    Example:
        >>> ds = SynthDataset(10, "train", seed=0, config=SynthConfig(width=64, height=48))
        >>> len(ds), ds[3].image.shape
        (10, (48, 64, 3))
    """

    def __init__(self, length: int, split: str = "train", seed: int = 0, config: SynthConfig | None = None) -> None:
        check_range("length", length, 0, None, integer=True)
        check_range("seed", seed, 0, None, integer=True)
        split_key(split)
        if config is not None and not isinstance(config, SynthConfig):
            raise InputError(f"config must be a SynthConfig or None, got {describe(config)}")
        self.length = int(length)
        self.split = split
        self.seed = int(seed)
        self.config = config if config is not None else SynthConfig()

    def __len__(self) -> int:
        return self.length

    def _index(self, index: Any) -> int:
        if isinstance(index, bool) or not isinstance(index, (int, np.integer)):
            raise InputError(f"index must be an int, got {describe(index)}")
        i = int(index)
        if not -self.length <= i < self.length:
            raise IndexError(f"index {i} out of range for {self.length} images")
        return i % self.length

    def scene(self, index: int) -> SynthScene:
        """The :class:`SynthScene` of image ``index``."""
        return render_scene(self.config, self.split, self._index(index), self.seed)

    def __getitem__(self, index: int) -> NOCSSample:
        return to_nocs_sample(self.scene(index))

    def __iter__(self) -> Iterator[NOCSSample]:
        for i in range(self.length):
            yield self[i]

    def __repr__(self) -> str:
        return f"SynthDataset(length={self.length}, split={self.split!r}, seed={self.seed})"


@dataclass(frozen=True)
class GenerateReport:
    """What :func:`generate` did.

    Attributes:
        written: images rendered and written now.
        skipped: images that were already complete (resume).
        seconds: wall time.
        list_file: the ``<split>_list.txt`` written.
    """

    written: int
    skipped: int
    seconds: float
    list_file: str


def _record(config: SynthConfig, split: str, seed: int) -> dict[str, Any]:
    record = {"generator": "lightproto.synth", "split": split, "seed": int(seed), "config": config.to_dict()}
    if config.photo_dirs:  # another photo set gives other images: resuming with it is refused
        record["photos"] = library_for(config).fingerprint()
    return record


def _check_record(split_dir: Path, record: dict[str, Any]) -> None:
    path = split_dir / _CONFIG_FILE
    if path.is_file():
        try:
            old = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            old = None
        if old != record:
            raise InputError(
                f"out_dir split {str(split_dir)!r} was generated with other options ({path}); "
                "resume with the same --seed and options, or write to another folder"
            )
    else:
        atomic_write_text(path, json.dumps(record, indent=1, sort_keys=True) + "\n")


def _render_and_write(job: tuple[SynthConfig, str, int, int, str]) -> int:
    config, split, index, seed, prefix = job
    write_scene(prefix, render_scene(config, split, index, seed))
    return index


def _init_worker() -> None:
    import cv2

    cv2.setNumThreads(1)  # one core per worker process


def _write_list(out: Path, split: str, complete: set[int]) -> Path:
    """Write ``OUT/<split>_list.txt`` listing the images of ``complete`` (indices), sorted."""
    rows = [scene_prefix(out, split, i).relative_to(out).as_posix() for i in sorted(complete)]
    path = out / f"{split}_list.txt"
    atomic_write_text(path, "".join(r + "\n" for r in rows))
    return path


def _complete_indices(out: Path, split: str, indices: range) -> set[int]:
    """The indices in ``indices`` and beyond them (earlier runs) whose image is complete."""
    top = max(indices.stop, _max_index(out / split) + 1)
    return {i for i in range(0, top) if is_complete(scene_prefix(out, split, i))}


def generate(
    out_dir: str | os.PathLike[str],
    split: str = "train",
    count: int = 1000,
    seed: int = 0,
    *,
    workers: int = 1,
    config: SynthConfig | None = None,
    start: int = 0,
    progress: Callable[[int], Any] | None = None,
) -> GenerateReport:
    """Render and write images ``start .. start + count - 1`` of a split, skipping complete ones.

    Args:
        out_dir: the dataset root (created).
        split: the stream and folder name ("train", "val", "test", ...).
        count: number of images (>= 0).
        seed: dataset seed (>= 0); image ``i`` is the same for every worker count.
        workers: processes (>= 1); 1 renders in this process.
        config: the :class:`SynthConfig` (None = defaults).
        start: first image index.
        progress: called with the number of images finished (written or skipped) after
            each one, e.g. ``tqdm.update``.

    Returns:
        A :class:`GenerateReport`.

    Raises:
        InputError: for bad arguments, or when ``out_dir/split`` holds images made with
            another seed or other options.
    """
    cfg = SynthConfig() if config is None else config
    if not isinstance(cfg, SynthConfig):
        raise InputError(f"config must be a SynthConfig or None, got {describe(config)}")
    if not isinstance(out_dir, (str, os.PathLike)):
        raise InputError(f"out_dir must be a folder path, got {describe(out_dir)}")
    split_key(split)
    check_range("count", count, 0, None, integer=True)
    check_range("seed", seed, 0, None, integer=True)
    check_range("workers", workers, 1, 256, integer=True)
    check_range("start", start, 0, None, integer=True)
    record = _record(cfg, split, int(seed))  # lists the photos first: a bad photo folder writes nothing
    out = Path(out_dir)
    split_dir = out / split
    split_dir.mkdir(parents=True, exist_ok=True)
    _check_record(split_dir, record)
    write_camera_file(split_dir, cfg.intrinsics)  # NOCSDataset reads the intrinsics from it
    t0 = time.perf_counter()
    indices = range(int(start), int(start) + int(count))
    complete = _complete_indices(out, split, indices)
    # The list exists before the first image is started and only ever lists complete images,
    # so a run killed at any point (kill -9 skips every finally) leaves no half-written image
    # for NOCSDataset(OUT, split) to find: with a list file it never walks the folders.
    list_file = _write_list(out, split, complete)
    todo = []
    skipped = 0
    for i in indices:
        if i in complete:
            skipped += 1
            if progress is not None:
                progress(1)
        else:
            todo.append((cfg, split, i, int(seed), str(scene_prefix(out, split, i))))
    written = 0
    last_list = time.perf_counter()

    def finished(index: int) -> None:
        nonlocal written, last_list
        written += 1
        complete.add(index)
        if progress is not None:
            progress(1)
        if time.perf_counter() - last_list > _LIST_EVERY_S:
            _write_list(out, split, complete)
            last_list = time.perf_counter()

    try:
        if workers == 1 or len(todo) <= 1:
            for job in todo:
                finished(_render_and_write(job))
        else:
            ctx = get_context("spawn")
            with ProcessPoolExecutor(max_workers=int(workers), mp_context=ctx, initializer=_init_worker) as pool:
                for index in pool.map(_render_and_write, todo, chunksize=max(1, min(8, len(todo) // (4 * workers)))):
                    finished(index)
    finally:
        list_file = _write_list(out, split, complete)
    log.info("synth %s: wrote %d, skipped %d images in %.1f s", split, written, skipped, time.perf_counter() - t0)
    return GenerateReport(written, skipped, time.perf_counter() - t0, str(list_file))


def _max_index(split_dir: Path) -> int:
    """The largest image index with a label file under ``split_dir`` (-1 if none)."""
    best = -1
    for folder in split_dir.iterdir():
        if folder.is_dir() and folder.name.isdigit():
            for f in folder.glob("*_label.pkl"):
                stem = f.name[: -len("_label.pkl")]
                if stem.isdigit():
                    best = max(best, int(folder.name) * IMAGES_PER_FOLDER + int(stem))
    return best
