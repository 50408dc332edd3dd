"""Termination Detection: Pearson similarity against np.corrcoef, its invariances, the detector."""

import cv2
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from sct_core.termination import NO_MATCH, Match, Preprocess, TerminationDetector, similarity


def _images(n, shape=(32, 32, 3), seed=0):
    return np.random.default_rng(seed).integers(0, 256, size=(n, *shape), dtype=np.uint8)


def test_similarity_matches_corrcoef():
    rng = np.random.default_rng(0)
    for _ in range(20):
        x = rng.normal(size=(8, 9, 3))
        y = 0.6 * x + rng.normal(size=x.shape)
        r = np.corrcoef(x.ravel(), y.ravel())[0, 1]
        assert similarity(x, y) == pytest.approx((r + 1) / 2, abs=1e-12)
    assert similarity(x, x) == pytest.approx(1.0)
    assert similarity(x, -x) == pytest.approx(0.0)


pixels = arrays(np.float64, (6, 7), elements=st.floats(0, 255, allow_nan=False, width=64))


@given(pixels, pixels, st.floats(0.01, 100), st.floats(-500, 500))
def test_similarity_invariant_to_brightness_and_contrast(x, y, a, b):
    if np.ptp(x) < 1e-3 or np.ptp(y) < 1e-3:
        return  # (near-)constant images: covered by the zero-variance test
    s = similarity(x, y)
    assert 0.0 <= s <= 1.0
    assert similarity(a * x + b, y) == pytest.approx(s, abs=1e-9)
    assert similarity(-a * x + b, y) == pytest.approx(1.0 - s, abs=1e-9)  # a < 0 flips r


def test_zero_variance_gives_one_half():
    x = np.full((5, 5), 0.1)  # its mean is not exactly 0.1 in float64: no fake variance
    assert similarity(x, np.random.default_rng(0).normal(size=(5, 5))) == 0.5
    assert similarity(x, x) == 0.5


def test_similarity_shape_mismatch():
    with pytest.raises(ValueError, match=r"same shape, got \(4, 4\) and \(16,\)"):
        similarity(np.zeros((4, 4)), np.zeros(16))


def test_preprocess_resize_and_luma():
    img = _images(1, (48, 40, 3))[0]
    gray = Preprocess(size=None, grayscale=True)(img)
    ref = cv2.cvtColor(img.astype(np.float32), cv2.COLOR_RGB2GRAY).ravel()
    np.testing.assert_allclose(gray, ref, atol=1e-3)
    small = Preprocess(size=16, grayscale=False)(img)
    assert small.shape == (16 * 16 * 3,) and small.dtype == np.float32
    assert Preprocess(size=None, grayscale=False)(img).shape == (48 * 40 * 3,)


@pytest.mark.parametrize("pre", [Preprocess(16, True), Preprocess(None, False), Preprocess(24, False)])
def test_detector_scores_match_naive_corrcoef(pre):
    mems, query = _images(12), _images(1, seed=1)[0]
    query = (0.5 * query + 0.5 * mems[4]).astype(np.uint8)  # most similar to memory 4
    det = TerminationDetector(0.9, pre)
    det.extend(mems, "t")
    det.add(_images(1, seed=5)[0], "other")  # another task's memories are never scored
    x = pre(query).astype(np.float64)
    naive = [(np.corrcoef(x, pre(m).astype(np.float64))[0, 1] + 1) / 2 for m in mems]
    top = det.top_k(query, "t", k=12)
    assert [m.index for m in top] == list(np.argsort(naive)[::-1])
    np.testing.assert_allclose([m.score for m in top], np.sort(naive)[::-1], atol=1e-5)
    best = det.best_match(query, "t")
    assert best.index == 4 and best == top[0]
    x = det.vector(query, "t")
    np.testing.assert_array_equal(np.sort(det.scores_of(x, "t"))[::-1], [m.score for m in top])
    with pytest.raises(ValueError, match="x must be a float32 vector"):
        det.scores_of(x.astype(np.float64), "t")
    assert [m.index for m in det.top_k(query, "t", 3)] == [m.index for m in top[:3]]


def test_full_resolution_224_rgb():
    det = TerminationDetector(0.99, Preprocess(size=None, grayscale=False))
    mems = _images(5, (224, 224, 3))
    det.extend(mems, "t")
    brighter = np.clip(mems[2].astype(np.float64) * 0.8 + 30, 0, 255)  # Pearson ignores it
    m = det.best_match(brighter, "t")
    assert m.index == 2 and m.score > 0.999
    assert det.should_stop(brighter, "t")


def test_should_stop_is_strict():
    mems = _images(3)
    det = TerminationDetector(0.5, Preprocess(8, True))
    det.extend(mems, "t")
    query = _images(1, seed=9)[0]
    s = det.best_match(query, "t").score
    det.threshold = s
    assert not det.should_stop(query, "t")  # equal is not "exceeds"
    det.threshold = np.nextafter(s, 0.0)
    assert det.should_stop(query, "t")


def test_empty_task_clear_and_counts():
    det = TerminationDetector(0.5)
    img = _images(1)[0]
    assert det.best_match(img, "t") == NO_MATCH and not NO_MATCH.found
    assert det.top_k(img, "t") == [] and not det.should_stop(img, "t")
    for i, m in enumerate(_images(20)):  # past the initial buffer: growth keeps earlier rows
        det.add(m, "t")
        assert det.best_match(m, "t").index == i
    det.add(img, "u")
    assert det.num_memories("t") == 20 and det.num_memories("u") == 1
    assert det.image("u", 0) is img
    det.clear("t")
    assert det.num_memories("t") == 0 and det.num_memories("u") == 1
    det.clear()
    assert det.num_memories("u") == 0


def test_constant_memory_scores_one_half():
    det = TerminationDetector(0.5, Preprocess(None, True))
    det.add(np.full((8, 8, 3), 77, np.uint8), "t")
    assert det.best_match(_images(1, (8, 8, 3))[0], "t") == Match(0.5, 0)


def test_detector_validation():
    with pytest.raises(ValueError, match="threshold must be in"):
        TerminationDetector(1.5)
    with pytest.raises(ValueError, match="Preprocess.size"):
        Preprocess(size=0)
    with pytest.raises(ValueError, match="Preprocess.grayscale"):
        Preprocess(grayscale="yes")
    det = TerminationDetector(0.5, Preprocess(None, False))
    det.add(_images(1)[0], "t")
    with pytest.raises(ValueError, match=r"image must have shape \(32, 32, 3\)"):
        det.best_match(_images(1, (16, 16, 3))[0], "t")
    with pytest.raises(ValueError, match="image must be a numeric"):
        det.add(np.zeros(5), "new")
    with pytest.raises(ValueError, match="k must be"):
        det.top_k(_images(1)[0], "t", 0)
