"""Options of the SynthNOCS scene generator: one frozen, self-validating dataclass."""

from __future__ import annotations

import os
from dataclasses import dataclass, fields
from typing import Any

from ...errors import InputError, describe
from ...types import CATEGORIES, Camera
from ...validation import check_bool, check_range

__all__ = ["SynthConfig", "REAL275_INTRINSICS", "SPLIT_KEYS"]

#: REAL275 intrinsics at 640 x 480 (shared/PAPER_NOTES.md E.3), the default camera.
REAL275_INTRINSICS = Camera(fx=591.0125, fy=590.16775, cx=322.525, cy=244.11084, width=640, height=480)

#: Fixed stream keys of the standard splits; any other split name is keyed by its CRC-32.
SPLIT_KEYS: dict[str, int] = {"train": 1, "val": 2, "test": 3}

_PHOTO_PROBS = ("photo_background_prob", "photo_surface_prob", "photo_object_prob", "photo_distractor_prob")


@dataclass(frozen=True)
class SynthConfig:
    """What a SynthNOCS scene may contain and how it is photographed.

    Every field has one default; ``dataclasses.replace`` re-validates. Ranges are
    ``(low, high)`` pairs sampled uniformly.

    Attributes:
        width, height: image size in pixels.
        camera: intrinsics for ``width`` x ``height``; None = the REAL275 camera resized
            to the image size (591.0 / 590.2 px focal length at 640 x 480).
        objects: (min, max) number of target objects per image (1-8 by the issue).
        category_weights: relative frequency of each of ``CATEGORIES`` (0 excludes one).
        repeat_prob: probability that an object repeats a category already in the scene,
            so that several instances of one category are common.
        distractors: (min, max) number of unlabelled distractor objects on the table
            (class 0 in ``_meta.txt``).
        clutter: (min, max) number of large unlabelled objects on the floor near the walls
            (background: not in the instance map).
        elevation_deg: camera elevation above the table plane, degrees.
        distance_m: distance from the camera to the point it looks at on the table, metres.
        roll_deg: maximal absolute camera roll, degrees.
        shadows: draw soft shadows of the objects on the table.
        sensor_effects: exposure and white-balance jitter, vignetting, blur and noise.
        min_visible_pixels: a target with fewer visible pixels is written like a
            distractor (no label entry, class 0 in ``_meta.txt``: an ignore region);
            a target with no visible pixel is not written at all.
        handle_min_fraction: a mug's handle counts as visible when its visible pixels
            are at least this fraction of the mug's visible pixels (and at least 3).
        mug_frame: "box" centres mugs on their tight box like every other object;
            "axis" puts the origin on the body axis with a box symmetric about it
            (object-deformnet's REAL275 / CAMERA25 mug labels, shared/PAPER_NOTES.md E.4).
        photo_dirs: folders of real photos (:class:`~lightproto.data.synth.photos.PhotoLibrary`)
            for domain randomisation; empty = procedural textures only, and the output is
            exactly that of a generator without photo options. The photo draws come from
            their own random stream, so layouts, poses, masks and depth are the same with
            and without photos: only the pixels' colours change.
        photo_background_prob: probability that a photo replaces the whole background
            (room, table and their shadows; objects then stand in front of the photo).
        photo_surface_prob: probability that each room surface (table top, floor, each
            wall) gets a photo texture instead of its procedural one.
        photo_object_prob: probability that each part of a target object gets a photo texture.
        photo_distractor_prob: the same for distractors and floor clutter.
        negatives: render object-free samples instead of scenes: a random crop of a photo
            of ``photo_dirs`` at the image size, with the sensor effects, an all-background
            instance map and no labels (training data for the foreground heads; the photos
            must show none of the six categories). Needs ``photo_dirs``.
    """

    width: int = 640
    height: int = 480
    camera: Camera | None = None
    objects: tuple[int, int] = (1, 8)
    category_weights: tuple[float, ...] = (1.0, 1.0, 1.0, 1.0, 1.0, 1.0)
    repeat_prob: float = 0.5
    distractors: tuple[int, int] = (0, 3)
    clutter: tuple[int, int] = (0, 3)
    elevation_deg: tuple[float, float] = (15.0, 75.0)
    distance_m: tuple[float, float] = (0.4, 1.5)
    roll_deg: float = 5.0
    shadows: bool = True
    sensor_effects: bool = True
    min_visible_pixels: int = 32
    handle_min_fraction: float = 0.02
    mug_frame: str = "box"
    photo_dirs: tuple[str, ...] = ()
    photo_background_prob: float = 0.3
    photo_surface_prob: float = 0.5
    photo_object_prob: float = 0.25
    photo_distractor_prob: float = 0.5
    negatives: bool = False

    def __post_init__(self) -> None:
        check_range("width", self.width, 8, 8192, integer=True)
        check_range("height", self.height, 8, 8192, integer=True)
        object.__setattr__(self, "width", int(self.width))
        object.__setattr__(self, "height", int(self.height))
        if self.camera is not None:
            if not isinstance(self.camera, Camera):
                raise InputError(f"camera must be a lightproto Camera or None, got {describe(self.camera)}")
            if self.camera.width is not None and (self.camera.width, self.camera.height) != (self.width, self.height):
                raise InputError(
                    f"camera must be for {self.width}x{self.height} images, got one for "
                    f"{self.camera.width}x{self.camera.height}; use camera.resized({self.width}, {self.height})"
                )
        self._pair("objects", 1, 254, integer=True)
        self._pair("distractors", 0, 64, integer=True)
        self._pair("clutter", 0, 16, integer=True)
        if self.objects[1] + self.distractors[1] > 254:
            raise InputError(
                f"objects + distractors must fit 254 instance ids, got {self.objects[1] + self.distractors[1]}"
            )
        w = tuple(self.category_weights)
        if len(w) != len(CATEGORIES):
            raise InputError(f"category_weights must have {len(CATEGORIES)} entries {list(CATEGORIES)}, got {len(w)}")
        for name, v in zip(CATEGORIES, w, strict=True):
            check_range(f"category_weights[{name}]", v, 0.0, None)
        if not sum(float(v) for v in w) > 0:
            raise InputError(f"category_weights must have a positive entry, got {list(w)}")
        object.__setattr__(self, "category_weights", tuple(float(v) for v in w))
        check_range("repeat_prob", self.repeat_prob, 0.0, 1.0)
        self._pair("elevation_deg", 1.0, 89.0)
        self._pair("distance_m", 0.1, 10.0)
        check_range("roll_deg", self.roll_deg, 0.0, 45.0)
        for name in ("shadows", "sensor_effects"):
            check_bool(name, getattr(self, name))
        check_range("min_visible_pixels", self.min_visible_pixels, 1, None, integer=True)
        object.__setattr__(self, "min_visible_pixels", int(self.min_visible_pixels))
        check_range("handle_min_fraction", self.handle_min_fraction, 0.0, 1.0)
        if self.mug_frame not in ("box", "axis"):
            raise InputError(f"mug_frame must be 'box' or 'axis', got {self.mug_frame!r}")
        dirs = self.photo_dirs
        if isinstance(dirs, (str, os.PathLike)) or not isinstance(dirs, (tuple, list)):
            raise InputError(f"photo_dirs must be a sequence of folder paths, got {describe(dirs)}")
        if not all(isinstance(d, (str, os.PathLike)) for d in dirs):
            raise InputError(f"photo_dirs must be a sequence of folder paths, got {describe(dirs)}")
        object.__setattr__(self, "photo_dirs", tuple(os.fspath(d) for d in dirs))
        for name in _PHOTO_PROBS:
            check_range(name, getattr(self, name), 0.0, 1.0)
            object.__setattr__(self, name, float(getattr(self, name)))
        check_bool("negatives", self.negatives)
        if self.negatives and not self.photo_dirs:
            raise InputError("photo_dirs must name the folders of object-free photos when negatives=True, got none")

    def _pair(self, name: str, low: float, high: float, integer: bool = False) -> None:
        v = getattr(self, name)
        if not isinstance(v, (tuple, list)) or len(v) != 2:
            raise InputError(f"{name} must be a (min, max) pair, got {describe(v)}")
        for x in v:
            check_range(name, x, low, high, integer=integer)
        if v[0] > v[1]:
            raise InputError(f"{name} must be (min, max) with min <= max, got {tuple(v)}")
        cast = int if integer else float
        object.__setattr__(self, name, (cast(v[0]), cast(v[1])))

    @property
    def intrinsics(self) -> Camera:
        """The camera used, with width and height set."""
        if self.camera is not None:
            c = self.camera
            return c if c.width is not None else Camera(c.fx, c.fy, c.cx, c.cy, self.width, self.height)
        if (self.width, self.height) == (640, 480):
            return REAL275_INTRINSICS
        return REAL275_INTRINSICS.resized(self.width, self.height)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict of the fields (the camera as a dict or None).

        Without ``photo_dirs`` the photo fields (and ``negatives`` when False) are left
        out, so a dataset written before they existed still resumes (its recorded options
        are the same dict).
        """
        d = {f.name: getattr(self, f.name) for f in fields(self)}
        if not self.photo_dirs:
            for name in ("photo_dirs", *_PHOTO_PROBS):
                del d[name]
        if not self.negatives:
            del d["negatives"]
        d["camera"] = None if self.camera is None else self.camera.to_dict()
        for k, v in d.items():
            if isinstance(v, tuple):
                d[k] = list(v)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> SynthConfig:
        """Inverse of :meth:`to_dict`."""
        kw = dict(d)
        if kw.get("camera") is not None:
            kw["camera"] = Camera(**kw["camera"])
        for k, v in kw.items():
            if isinstance(v, list):
                kw[k] = tuple(v)
        return cls(**kw)
