"""Small NOCS-format scenes of textured cuboids, written with lightproto's own writer."""

from __future__ import annotations

import numpy as np

from lightproto import Camera
from lightproto.data import write_sample
from lightproto.geometry import rotation_about_y
from lightproto.rasterize import rasterize

CAM = Camera(591.0125, 590.16775, 322.525, 244.11084, 640, 480)


def _rx(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def write_cuboid_scene(prefix, bank, rng, n_objects=3, image_size=(480, 640), camera=CAM):
    """Write one NOCS-format sample of textured cuboids posed on a plane; returns its GT."""
    H, W = image_size
    cats = rng.choice(bank.num_categories, size=n_objects, replace=False)
    xs = np.linspace(-0.22, 0.22, n_objects) + rng.uniform(-0.02, 0.02, n_objects)
    R = np.stack([_rx(rng.uniform(0.4, 0.9)) @ rotation_about_y(rng.uniform(0, 2 * np.pi)) for _ in cats])
    t = np.stack([[x, rng.uniform(-0.05, 0.08), rng.uniform(0.9, 1.1)] for x in xs])
    scales = bank.mean_scales[cats] * rng.uniform(0.9, 1.1, n_objects)
    sizes = bank.extents[cats] * np.exp(rng.normal(0, 0.08, (n_objects, 3)))
    sizes /= np.linalg.norm(sizes, axis=1, keepdims=True)
    r = rasterize(bank, cats, R, t, camera.K, H, W, 1, scales=scales, deformations=sizes / bank.extents[cats],
                  occlusion="zbuffer")
    imap = np.full((H, W), 255, np.uint8)
    fg = r.object_index >= 0
    imap[fg] = r.object_index[fg] + 1
    image = rng.integers(0, 255, (H, W, 3), dtype=np.uint8)
    nocs = np.full((H, W, 3), np.nan)
    nocs[fg] = r.points_obj[fg] * (sizes / bank.extents[cats])[r.object_index[fg]]
    write_sample(prefix, image=image, instance_map=imap, category_ids=cats, instance_ids=np.arange(1, n_objects + 1),
                 model_names=[f"m{i}" for i in range(n_objects)], rotations=R, translations=t, scales=scales,
                 sizes=sizes, nocs=nocs)
    return cats, R, t, scales, sizes
