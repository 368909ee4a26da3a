"""The prefetching pipeline and Detector.detect_many on top of it: same results, in order, errors in place."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from lightproto import Camera, InputError
from lightproto._pipeline import prefetch
from lightproto.imageio import read_image

EXAMPLES = [f"examples/data/synthnocs/demo/00000/000{i}_color.png" for i in range(4)]
EXAMPLE_CAMERA = Camera(591.0125, 590.16775, 322.525, 244.11084, 640, 480)


@pytest.mark.parametrize("depth", [0, 1, 3])
def test_prefetch_keeps_order_and_delivers_errors_with_their_item(depth):
    out = list(prefetch(range(6), lambda x: 10 // (x - 3), depth))
    assert [o.item for o in out] == list(range(6))
    assert [o.value for o in out if o.error is None] == [-4, -5, -10, 10, 5]
    assert isinstance(out[3].error, ZeroDivisionError)
    with pytest.raises(ZeroDivisionError):
        out[3].get()


def test_prefetch_runs_ahead_but_bounded():
    started: list[int] = []

    def slow(x):
        started.append(x)
        return x

    it = prefetch(range(100), slow, depth=2)
    assert next(it).value == 0
    time.sleep(0.3)
    assert len(started) <= 1 + 2 + 1  # the one taken, the queue, the one waiting to be put
    it.close()  # closing stops the thread
    assert not any(t.name == "lightproto-prefetch" and t.is_alive() for t in threading.enumerate())


def test_prefetch_reraises_a_failing_iterable():
    def items():
        yield 1
        raise RuntimeError("camera unplugged")

    it = prefetch(items(), lambda x: x, depth=1)
    assert next(it).value == 1
    with pytest.raises(RuntimeError, match="unplugged"):
        next(it)


@pytest.mark.slow
def test_detect_many_with_prefetch_equals_the_plain_loop():
    from lightproto.detector import default_detector

    det = default_detector()
    frames = [read_image(p) for p in EXAMPLES]
    plain = [det(f, EXAMPLE_CAMERA) for f in frames]
    for prefetched in (list(det.detect_many(frames, EXAMPLE_CAMERA, prefetch=1)),
                       list(det.detect_many(frames, EXAMPLE_CAMERA, prefetch=0))):
        assert [len(x) for x in prefetched] == [len(x) for x in plain]
        for a, b in zip(prefetched, plain, strict=True):
            for x, y in zip(a, b, strict=True):
                assert x.category == y.category
                np.testing.assert_allclose(x.translation, y.translation, rtol=1e-6)
                np.testing.assert_allclose(x.rotation, y.rotation, atol=1e-6)
    # an image that fails raises in its turn, after the earlier ones were yielded
    it = det.detect_many([frames[0], np.zeros((5, 5)), frames[1]], EXAMPLE_CAMERA.resized(640, 480))
    assert len(next(it)) == len(plain[0])
    with pytest.raises(InputError):
        next(it)
    with pytest.raises(InputError, match="prefetch"):
        next(iter(det.detect_many(frames, EXAMPLE_CAMERA, prefetch=-1)))
