"""Domain randomisation with real photos: photo backdrops, photo textures, object-free photo samples.

SynthNOCS draws a scene's layout from the scene's generator (:func:`scene_rng`). The photo
choices here come from a second, independent stream of the same image
(:func:`photo_rng`), and only swap textures or the background *after* the layout is
drawn. So a scene with photos has exactly the layout, poses, instance map, NOCS and depth
of the same scene without them, and a config without ``photo_dirs`` never touches this
module: its output is the generator's without photo options, bit for bit.

For each image, in this order:

1. with probability ``photo_background_prob`` a photo crop replaces the whole background
   (room, table, shadows);
2. each room surface (table top with its edge, floor, four walls, ceiling) gets a photo
   texture with probability ``photo_surface_prob``, tiled seamlessly (mirrored);
3. each part of each object gets a photo texture with probability ``photo_object_prob``
   (targets) or ``photo_distractor_prob`` (distractors and floor clutter); the material's
   gloss, metal and emission stay.

Object-free samples (``SynthConfig(negatives=True)``) are photo crops at the image size
with the renderer's sensor effects, an instance map of background only and no labels:
training data for the foreground heads that contains none of the six categories.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from numpy.typing import NDArray

from ...errors import InputError
from .appearance import Material
from .config import SynthConfig
from .photos import PhotoLibrary, shared_library, srgb8_to_linear
from .scene import SceneLayout

__all__ = ["photo_rng", "library_for", "randomize_layout", "photo_backdrop", "PHOTO_STREAM", "NEGATIVE_SCALE"]

#: Extra SeedSequence word of the photo stream (ASCII "PHOT"), so it never meets a scene stream.
PHOTO_STREAM = 0x50484F54
#: Linear crop fraction of an object-free sample's photo (see PhotoLibrary.crop).
NEGATIVE_SCALE = (0.3, 1.0)
#: Side of a photo texture crop for object parts and for room surfaces, pixels.
_OBJECT_TEXTURE = 128
_SURFACE_TEXTURE = 256
#: Room surface ids (Room.materials order): 0 table top, 1 table edge, 2 floor, 3-6 walls, 7 ceiling.
_TABLE_TOP, _TABLE_EDGE = 0, 1

F32 = NDArray[np.float32]


def photo_rng(seed: int, split_key: int, index: int) -> np.random.Generator:
    """The photo stream of image ``index``: ``SeedSequence([seed, split_key, index, PHOTO_STREAM])``."""
    return np.random.default_rng(np.random.SeedSequence([int(seed), int(split_key), int(index), PHOTO_STREAM]))


def library_for(config: SynthConfig) -> PhotoLibrary:
    """The process-wide :class:`PhotoLibrary` of ``config.photo_dirs`` (refuses an empty one)."""
    if not config.photo_dirs:
        raise InputError("photo_dirs must name at least one folder of photos, got none")
    lib = shared_library(config.photo_dirs)
    if len(lib) == 0:
        raise InputError(f"photo_dirs must hold at least one image, got none under {list(config.photo_dirs)}")
    return lib


def _photo_material(material: Material, texture: F32, wrap_v: bool = False) -> Material:
    return dataclasses.replace(material, texture=texture, wrap_v=wrap_v)


def photo_backdrop(library: PhotoLibrary, rng: np.random.Generator, height: int, width: int) -> F32:
    """A photo crop of the image size as linear RGB (H, W, 3) float32 in [0, 1]."""
    return srgb8_to_linear(library.crop(rng, (height, width), scale=NEGATIVE_SCALE))


def randomize_layout(
    layout: SceneLayout, config: SynthConfig, library: PhotoLibrary, rng: np.random.Generator
) -> tuple[SceneLayout, F32 | None]:
    """Swap textures of ``layout`` for photo textures and maybe pick a photo backdrop.

    Args:
        layout: the scene's layout (not modified).
        config: gives the probabilities (``photo_*_prob``).
        library: the photos.
        rng: the image's photo stream (:func:`photo_rng`).

    Returns:
        (the layout with the new materials, the backdrop as (H, W, 3) float32 linear RGB
        or None). Geometry, poses and roles are those of ``layout``.
    """
    H, W = int(layout.camera.height or 0), int(layout.camera.width or 0)
    backdrop = None
    if rng.random() < config.photo_background_prob:
        backdrop = photo_backdrop(library, rng, H, W)
    room = layout.room
    mats = list(room.materials)
    for sid in range(len(mats)):
        if sid == _TABLE_EDGE:
            continue  # follows the table top
        if rng.random() < config.photo_surface_prob:
            tex = library.texture(rng, _SURFACE_TEXTURE, tile=True)
            mats[sid] = _photo_material(mats[sid], tex, wrap_v=True)
            if sid == _TABLE_TOP:
                edge = (tex * np.float32(rng.uniform(0.5, 0.9))).astype(np.float32)
                mats[_TABLE_EDGE] = _photo_material(mats[_TABLE_EDGE], edge, wrap_v=True)
    objects = []
    for obj in layout.objects:
        p = config.photo_object_prob if obj.role == "target" else config.photo_distractor_prob
        materials = list(obj.model.materials)
        changed = False
        for k in range(len(materials)):
            if rng.random() < p:
                materials[k] = _photo_material(materials[k], library.texture(rng, _OBJECT_TEXTURE))
                changed = True
        if changed:
            obj = dataclasses.replace(obj, model=dataclasses.replace(obj.model, materials=tuple(materials)))
        objects.append(obj)
    new_room = dataclasses.replace(room, materials=tuple(mats))
    return dataclasses.replace(layout, objects=tuple(objects), room=new_room), backdrop
