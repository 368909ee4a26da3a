"""PhotoLibrary: listing rules, bounded decoding, the bounded cache, deterministic crops and textures."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from lightproto.data.synth.photos import DEFAULT_EXCLUDE, PhotoLibrary
from lightproto.errors import InputError
from lightproto.testing.photos import gradient_photo


@pytest.fixture
def photo_dir(tmp_path):
    d = tmp_path / "photos"
    (d / "sub").mkdir(parents=True)
    cv2.imwrite(str(d / "b.png"), gradient_photo(300, 400, 1))
    cv2.imwrite(str(d / "a.jpg"), gradient_photo(600, 800, 2))
    cv2.imwrite(str(d / "sub" / "c.webp"), gradient_photo(320, 320, 3))
    cv2.imwrite(str(d / "tiny.png"), gradient_photo(40, 50, 4))  # below min_side
    cv2.imwrite(str(d / ".hidden.png"), gradient_photo(300, 300, 5))
    (d / "notes.txt").write_text("not a photo")
    (d / "broken.jpg").write_bytes(b"\xff\xd8\xff garbage")
    return d


def test_lists_images_recursively_sorted_and_skips_others(photo_dir):
    lib = PhotoLibrary([photo_dir], min_side=100)
    names = [p[len(str(photo_dir)) + 1 :] for p in lib.paths]
    assert names == ["a.jpg", "b.png", "sub/c.webp"]
    assert len(PhotoLibrary([photo_dir], min_side=10)) == 4  # tiny.png too
    assert len(PhotoLibrary([photo_dir / "b.png"], min_side=10)) == 1  # a single file


def test_exclusions_resolution_variants_and_pixel_limit(tmp_path):
    pics = tmp_path / "wallpapers" / "Cups" / "contents" / "images"
    pics.mkdir(parents=True)
    other = tmp_path / "wallpapers" / "Hills" / "contents" / "images"
    other.mkdir(parents=True)
    for w, h in ((400, 300), (800, 600), (1600, 1200)):
        cv2.imwrite(str(other / f"{w}x{h}.png"), gradient_photo(h, w))
    cv2.imwrite(str(pics / "800x600.png"), gradient_photo(600, 800))
    cv2.imwrite(str(other / "1080x1920.png"), gradient_photo(1920, 1080))  # a portrait phone variant: not taken
    cv2.imwrite(str(other.parent / "screenshot.png"), gradient_photo(300, 400))  # KDE's thumbnail of the same
    cv2.imwrite(str(tmp_path / "Wine_by_Jakkub_Mede.jpg"), gradient_photo(300, 400))
    lib = PhotoLibrary([tmp_path], max_side=700, exclude=("Cups", *DEFAULT_EXCLUDE))
    # one picture per variant folder: the smallest that reaches max_side; the excluded ones are gone
    assert [p[len(str(tmp_path)) + 1 :] for p in lib.paths] == ["wallpapers/Hills/contents/images/800x600.png"]

    def names(lib):
        return [p.split("/")[-1] for p in lib.paths]

    # none reaches 5000 px: the largest landscape variant; without the default patterns the thumbnail is back
    assert names(PhotoLibrary([tmp_path], max_side=5000, exclude=("Cups",))) == [
        "Wine_by_Jakkub_Mede.jpg", "1600x1200.png", "screenshot.png"
    ]  # fmt: skip
    # headers above max_pixels are skipped before anything is decoded
    assert names(PhotoLibrary([tmp_path], max_pixels=500_000, exclude=("Cups", *DEFAULT_EXCLUDE))) == ["800x600.png"]


def test_decoding_is_bounded_and_jpegs_decode_reduced(photo_dir):
    lib = PhotoLibrary([photo_dir], max_side=200, min_side=100)
    for i in range(len(lib)):
        img = lib.load(i)
        assert img.dtype == np.uint8 and img.ndim == 3 and max(img.shape[:2]) <= 200
        assert not img.flags.writeable
    a = lib.load(lib.paths.index(str(photo_dir / "a.jpg")))
    assert a.shape == (150, 200, 3)  # 800x600 read at 1/2 (400x300), then resized to 200 px
    full = cv2.imread(str(photo_dir / "a.jpg"))[..., ::-1]
    ref = cv2.resize(full, (200, 150), interpolation=cv2.INTER_AREA)
    assert np.abs(a.astype(int) - ref).mean() < 3.0  # the same picture, RGB order


def test_cache_is_bounded_and_least_recently_used(photo_dir):
    probe = PhotoLibrary([photo_dir], max_side=120, min_side=100)
    sizes = [probe.load(i).nbytes for i in range(len(probe))]
    lib = PhotoLibrary([photo_dir], max_side=120, min_side=100, cache_bytes=sizes[0] + sizes[1])
    a0 = lib.load(0)
    assert lib.load(0) is a0  # a hit
    lib.load(1)
    lib.load(2)  # evicts photo 0, the least recently used
    assert lib.cached_bytes <= lib.cache_bytes
    assert lib.load(0) is not a0 and np.array_equal(lib.load(0), a0)
    none = PhotoLibrary([photo_dir], min_side=100, cache_bytes=0)
    none.load(0)
    assert none.cached_bytes == 0


def test_crops_and_textures_are_deterministic_with_the_seed(photo_dir):
    lib = PhotoLibrary([photo_dir], min_side=100)
    a = lib.crop(np.random.default_rng(7), (48, 64))
    b = lib.crop(np.random.default_rng(7), (48, 64))
    c = lib.crop(np.random.default_rng(8), (48, 64))
    assert a.shape == (48, 64, 3) and a.dtype == np.uint8
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    t = lib.texture(np.random.default_rng(1), 32)
    assert t.shape == (32, 64, 3) and t.dtype == np.float32 and 0.0 <= t.min() and t.max() <= 1.0
    assert np.array_equal(t[:, 32:], t[:, :32][:, ::-1])  # mirrored: u wraps without a seam
    tt = lib.texture(np.random.default_rng(1), 32, tile=True)
    assert tt.shape == (64, 64, 3) and np.array_equal(tt[32:], tt[:32][::-1])


def test_a_constant_photo_crops_to_its_colour(tmp_path):
    cv2.imwrite(str(tmp_path / "c.png"), np.full((300, 400, 3), (30, 60, 90), np.uint8))  # BGR
    lib = PhotoLibrary([tmp_path])
    crop = lib.crop(np.random.default_rng(0), (30, 40))
    assert (crop == np.array([90, 60, 30], np.uint8)).all()


def test_bad_arguments_and_empty_libraries_are_refused(tmp_path):
    with pytest.raises(InputError, match="folders must be existing"):
        PhotoLibrary([tmp_path / "missing"])
    with pytest.raises(InputError, match="max_side"):
        PhotoLibrary([tmp_path], max_side=4)
    with pytest.raises(InputError, match="exclude"):
        PhotoLibrary([tmp_path], exclude="Cups")
    empty = PhotoLibrary([tmp_path])
    assert len(empty) == 0
    with pytest.raises(InputError, match="at least one image"):
        empty.crop(np.random.default_rng(0), (8, 8))


def test_sized_copies_and_symlinks_count_once(tmp_path):
    cv2.imwrite(str(tmp_path / "Elephants.jpg"), gradient_photo(300, 400))
    cv2.imwrite(str(tmp_path / "Elephants_3840x2160.jpg"), gradient_photo(600, 800))
    cv2.imwrite(str(tmp_path / "Other_1x1.png"), gradient_photo(300, 400))  # no "Other.png": a picture of its own
    (tmp_path / "link.jpg").symlink_to(tmp_path / "Elephants.jpg")
    names = [p[len(str(tmp_path)) + 1 :] for p in PhotoLibrary([tmp_path, tmp_path]).paths]
    assert names == ["Elephants.jpg", "Other_1x1.png"]


def test_the_linear_lookup_table_equals_the_power_law():
    from lightproto.data.synth.appearance import to_linear
    from lightproto.data.synth.photos import srgb8_to_linear

    v = np.arange(256, dtype=np.uint8).reshape(16, 16)
    assert np.array_equal(srgb8_to_linear(v), to_linear(v.astype(np.float32) * np.float32(1.0 / 255.0)))


@pytest.mark.parametrize(
    "folder", [("site-packages", "skimage", "data"), ("sklearn", "datasets", "images"), ("opencv-doc", "examples")]
)
def test_the_projects_real_photo_test_images_are_refused(tmp_path, folder):
    d = tmp_path.joinpath(*folder)
    d.mkdir(parents=True)
    cv2.imwrite(str(d / "coffee.png"), gradient_photo(300, 400))
    with pytest.raises(InputError, match="real-photo test images"):
        PhotoLibrary([tmp_path])
    samples = tmp_path / "opencv" / "samples" / "data"
    ok = tmp_path / "mine" / "samples" / "data"  # "samples/data" alone is not OpenCV's
    ok.mkdir(parents=True)
    cv2.imwrite(str(ok / "x.png"), gradient_photo(300, 400))
    assert len(PhotoLibrary([ok])) == 1
    samples.mkdir(parents=True)
    cv2.imwrite(str(samples / "fruits.jpg"), gradient_photo(300, 400))
    with pytest.raises(InputError, match="real-photo test images"):
        PhotoLibrary([samples])
