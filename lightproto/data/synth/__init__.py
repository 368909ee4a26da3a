"""SynthNOCS: procedural tabletop scenes of the six NOCS categories, with exact 9D ground truth.

Scenes hold 1-8 objects (bottle, bowl, camera, can, laptop, mug) with real intra-class
shape variation, resting on a textured table in a room with unlabelled distractors and
clutter, lit by a directional light with soft shadows, photographed from 15-75 deg
elevation at 0.4-1.5 m with the REAL275 camera. Images are written in the NOCS layout
(``_color/_mask/_coord/_depth.png``, ``_meta.txt``, ``_label.pkl``) so that
:class:`lightproto.data.NOCSDataset` reads SynthNOCS, REAL275 and CAMERA25 alike.

Image ``i`` of split ``s`` with seed ``k`` is a pure function of ``(config, s, i, k)``:

>>> from lightproto.data.synth import SynthConfig, render_scene
>>> scene = render_scene(SynthConfig(width=160, height=120), "train", index=0, seed=0)
>>> scene.image.shape, scene.instance_map.shape
((120, 160, 3), (120, 160))

With ``SynthConfig(photo_dirs=...)`` real photos (a :class:`PhotoLibrary`) become backdrops
and textures of rooms, objects and distractors (domain randomisation; the layout and ground
truth stay those of the same image without photos), and ``SynthConfig(negatives=True)``
renders object-free photo samples instead of scenes; sources and licences:
``docs/photo_sources.md``.

``generate(out_dir, split, count, seed, workers=...)`` writes a dataset (resumable);
``SynthDataset(length, split, seed)`` renders NOCSSample items on the fly for a training
loop; ``preview(path, ...)`` writes a contact sheet. Object conventions (canonical
axes) are documented in :mod:`lightproto.data.synth.shapes`.
"""

from __future__ import annotations

from .config import REAL275_INTRINSICS, SynthConfig
from .dataset import GenerateReport, SynthDataset, generate, scene_prefix, to_nocs_sample, write_scene
from .generator import SynthInstance, SynthScene, render_scene, scene_rng, split_key
from .photos import PhotoLibrary
from .preview import contact_sheet, preview
from .shapes import ObjectModel, make_distractor, make_object

__all__ = [
    "SynthConfig",
    "REAL275_INTRINSICS",
    "SynthScene",
    "SynthInstance",
    "render_scene",
    "scene_rng",
    "split_key",
    "write_scene",
    "generate",
    "GenerateReport",
    "scene_prefix",
    "SynthDataset",
    "to_nocs_sample",
    "preview",
    "contact_sheet",
    "PhotoLibrary",
    "ObjectModel",
    "make_object",
    "make_distractor",
]
