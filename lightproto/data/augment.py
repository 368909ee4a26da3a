"""Photometric training augmentation of shared/PAPER_NOTES.md C.6 (no geometric changes).

The official pipeline: a colour jitter (brightness, contrast, saturation 0.2, hue 0.05),
then an HSV boost applied to every image (saturation x U[1.25, 1.45], value x U[1.15, 1.35];
the official condition ``rand() > 0`` is always true), then with probability 0.2 each a
sharpen kernel, a linear motion blur and a Gaussian blur, then Gaussian noise
(sigma = randint(15) w.p. 0.8 else randint(25)) and w.p. 0.2 extra N(0, 7) noise.
Geometry (and so every annotation) is unchanged.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from ..validation import as_image, check_range

__all__ = ["PhotometricAugment"]


@dataclass(frozen=True)
class PhotometricAugment:
    """Seeded photometric augmentation; call it with an image and a Generator.

    Attributes:
        brightness, contrast, saturation: colour-jitter strengths (factor in [1 - x, 1 + x]).
        hue: hue jitter in fractions of a full turn, in [-hue, hue].
        hsv_boost: apply the official always-on HSV boost.
        p_sharpen, p_motion_blur, p_gaussian_blur, p_extra_noise: probabilities.
        noise_sigma_max: upper bounds (exclusive) of the noise sigma draws, 8-bit levels.

    Example:
        >>> img = np.full((8, 8, 3), 128, np.uint8)
        >>> out = PhotometricAugment()(img, np.random.default_rng(0))
        >>> out.shape, out.dtype
        ((8, 8, 3), dtype('uint8'))
    """

    brightness: float = 0.2
    contrast: float = 0.2
    saturation: float = 0.2
    hue: float = 0.05
    hsv_boost: bool = True
    p_sharpen: float = 0.2
    p_motion_blur: float = 0.2
    p_gaussian_blur: float = 0.2
    p_extra_noise: float = 0.2
    noise_sigma_max: tuple[int, int] = (15, 25)

    def __post_init__(self) -> None:
        for name in ("brightness", "contrast", "saturation"):
            check_range(name, getattr(self, name), 0.0, 1.0)
        check_range("hue", self.hue, 0.0, 0.5)
        for name in ("p_sharpen", "p_motion_blur", "p_gaussian_blur", "p_extra_noise"):
            check_range(name, getattr(self, name), 0.0, 1.0)

    def __call__(self, image: NDArray[np.uint8], rng: np.random.Generator) -> NDArray[np.uint8]:
        """Augment an (H, W, 3) uint8 RGB image; returns a new array."""
        img = as_image(image, min_size=1).astype(np.float32)
        img = self._color_jitter(img, rng)
        if self.hsv_boost:
            hsv = cv2.cvtColor(np.clip(img, 0, 255).astype(np.uint8), cv2.COLOR_RGB2HSV).astype(np.float32)
            hsv[..., 1] *= rng.uniform(1.25, 1.45)
            hsv[..., 2] *= rng.uniform(1.15, 1.35)
            img = cv2.cvtColor(np.clip(hsv, 0, 255).astype(np.uint8), cv2.COLOR_HSV2RGB).astype(np.float32)
        if rng.random() < self.p_sharpen:
            k = -np.ones((3, 3), np.float32)
            k[1, 1] = rng.uniform(9.0, 12.0)
            img = cv2.filter2D(img, -1, k / k.sum()).astype(np.float32, copy=False)
        if rng.random() < self.p_motion_blur:
            length = int(rng.integers(1, 16))
            kernel = np.zeros((length, length), np.float32)
            kernel[length // 2, :] = 1.0
            rot = cv2.getRotationMatrix2D(((length - 1) / 2.0, (length - 1) / 2.0), float(rng.uniform(0, 360)), 1.0)
            kernel = cv2.warpAffine(kernel, rot, (length, length)).astype(np.float32, copy=False)
            if kernel.sum() > 0:
                img = cv2.filter2D(img, -1, kernel / kernel.sum()).astype(np.float32, copy=False)
        if rng.random() < self.p_gaussian_blur:
            ksize = 3 if rng.random() < 0.8 else 5
            img = cv2.GaussianBlur(img, (ksize, ksize), float(rng.uniform(0.0, 1.0))).astype(np.float32, copy=False)
        sigma = (
            int(rng.integers(self.noise_sigma_max[0]))
            if rng.random() < 0.8
            else int(rng.integers(self.noise_sigma_max[1]))
        )
        if sigma > 0:
            img = img + rng.normal(0.0, sigma, img.shape).astype(np.float32)
        if rng.random() < self.p_extra_noise:
            img = img + rng.normal(0.0, 7.0, img.shape).astype(np.float32)
        return np.clip(np.rint(img), 0, 255).astype(np.uint8)

    def _color_jitter(self, img: NDArray[np.float32], rng: np.random.Generator) -> NDArray[np.float32]:
        # torchvision applies the four jitters in a random order; so do we.
        for op in rng.permutation(4):
            if op == 0 and self.brightness > 0:
                img = img * rng.uniform(1 - self.brightness, 1 + self.brightness)
            elif op == 1 and self.contrast > 0:
                gray_mean = float(np.mean(img @ np.array([0.299, 0.587, 0.114], np.float32)))
                f = rng.uniform(1 - self.contrast, 1 + self.contrast)
                img = (img - gray_mean) * f + gray_mean
            elif op == 2 and self.saturation > 0:
                gray = (img @ np.array([0.299, 0.587, 0.114], np.float32))[..., None]
                f = rng.uniform(1 - self.saturation, 1 + self.saturation)
                img = (img - gray) * f + gray
            elif op == 3 and self.hue > 0:
                hsv = cv2.cvtColor(np.clip(img, 0, 255).astype(np.uint8), cv2.COLOR_RGB2HSV_FULL).astype(np.int32)
                hsv[..., 0] = (hsv[..., 0] + int(round(rng.uniform(-self.hue, self.hue) * 256))) % 256
                img = cv2.cvtColor(hsv.astype(np.uint8), cv2.COLOR_HSV2RGB_FULL).astype(np.float32)
            img = np.clip(img, 0, 255)
        return img
