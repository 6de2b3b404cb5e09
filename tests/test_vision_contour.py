"""Contour baseline: areas of drawn shapes against their analytic areas, and the area -> % map."""

import cv2
import numpy as np
import pytest
from test_vision_synth import Scene, make_set, render

from vision.contour import (
    AreaToDeformationMap,
    ContourConfig,
    contour_area_px,
    contour_areas_px,
    multi_otsu_thresholds,
)


def _canvas(rng, size=96):
    return np.clip(rng.normal(30, 4, (size, size, 3)), 0, 255).astype(np.uint8)


@pytest.mark.parametrize("method", ["otsu", "canny"])
def test_filled_rectangle_area(method):
    rng = np.random.default_rng(0)
    img = _canvas(rng)
    w, h = 41, 29
    cv2.rectangle(img, (20, 30), (20 + w - 1, 30 + h - 1), (220, 210, 200), thickness=cv2.FILLED)
    area = contour_area_px(img, ContourConfig(method=method))
    assert area == pytest.approx(w * h, rel=0.03)


@pytest.mark.parametrize("method", ["otsu", "canny"])
def test_filled_circle_area(method):
    rng = np.random.default_rng(1)
    img = _canvas(rng)
    r = 22
    cv2.circle(img, (48, 46), r, (200, 190, 230), thickness=cv2.FILLED)
    area = contour_area_px(img, ContourConfig(method=method))
    assert area == pytest.approx(np.pi * r**2, rel=0.03)


def test_saturation_channel_separates_coloured_phantom_from_grey():
    rng = np.random.default_rng(2)
    img = np.full((80, 80, 3), 150, np.uint8)  # grey table, as bright as the phantom
    img = np.clip(img + rng.normal(0, 3, img.shape), 0, 255).astype(np.uint8)
    cv2.rectangle(img, (10, 10), (49, 39), (200, 120, 110), thickness=cv2.FILLED)  # pink 40 x 30
    assert contour_area_px(img, ContourConfig(channel="saturation", method="otsu")) == pytest.approx(
        1200, rel=0.03)


def test_multi_otsu_splits_three_levels():
    rng = np.random.default_rng(3)
    vals = np.concatenate([rng.normal(40, 5, 3000), rng.normal(130, 5, 1000), rng.normal(220, 5, 2000)])
    img = np.clip(vals, 0, 255).astype(np.uint8)
    t1, t2 = multi_otsu_thresholds(img.reshape(60, 100))
    # each group falls in its own class: (.., t1], (t1, t2], (t2, ..)
    assert img[:3000].max() <= t1 < img[3000:4000].min()
    assert img[3000:4000].max() <= t2 < img[4000:].min()


def test_notched_phantom_area_excludes_the_knife():
    sc = Scene()
    rng = np.random.default_rng(4)
    for pct in (0.0, 33.0, 67.0, 100.0):
        img = render(pct, rng, sc)
        assert contour_area_px(img) == pytest.approx(sc.phantom_area_px(pct), rel=0.03)


def test_linear_map_recovers_a_linear_area_law():
    pct = np.linspace(0, 100, 21)
    area = 1500.0 * (1 - 0.2 * pct / 100)  # 20 % of the area lost at 100 %
    m = AreaToDeformationMap.fit(area, pct, kind="linear")
    assert m.reference_area_px == pytest.approx(1500.0)
    assert m.params["slope"] == pytest.approx(500.0)
    assert np.allclose(m(area), pct, atol=1e-6)
    m2 = AreaToDeformationMap.from_dict(m.to_dict())
    assert np.allclose(m2(area), m(area))


def test_isotonic_map_is_monotone_and_fits_a_curved_law():
    rng = np.random.default_rng(5)
    pct = rng.uniform(0, 100, 200)
    pct[:10] = 0
    area = 1500.0 * (1 - 0.2 * (pct / 100) ** 2)  # area loss quadratic in deformation
    lin = AreaToDeformationMap.fit(area, pct, kind="linear")
    iso = AreaToDeformationMap.fit(area, pct, kind="isotonic")
    grid = np.linspace(1200, 1500, 50)
    assert np.all(np.diff(iso(grid)) <= 1e-9)  # more area -> not more deformation
    rmse = lambda m: float(np.sqrt(np.mean((m(area) - pct) ** 2)))  # noqa: E731
    assert rmse(iso) < 0.5 * rmse(lin)


def test_contour_baseline_on_rendered_images_tracks_deformation():
    rng = np.random.default_rng(6)
    tr, te = make_set(60, rng, continuous=True), make_set(40, rng, continuous=True)
    tr["pct"][:6] = 0.0
    tr["images"][:6] = np.stack([render(0.0, rng) for _ in range(6)])
    m = AreaToDeformationMap.fit(contour_areas_px(tr["images"]), tr["pct"], kind="linear")
    err = m(contour_areas_px(te["images"])) - te["pct"]
    assert float(np.sqrt(np.mean(err**2))) < 8.0  # a 30 % spread would be chance


def test_map_refuses_bad_input():
    with pytest.raises(ValueError, match="reference_area_px"):
        AreaToDeformationMap.fit([100.0, 90.0], [10.0, 20.0])
    with pytest.raises(ValueError, match="kind"):
        AreaToDeformationMap(100.0, kind="spline")
    with pytest.raises(TypeError, match="uint8"):
        contour_area_px(np.zeros((20, 20, 3), np.float32))


def test_three_class_otsu_on_a_two_level_image_keeps_the_bright_shape():
    """Unblurred, a bright rectangle on a flat background has two grey levels and no three-class split: the mask is
    the rectangle (its analytic area), not the whole frame; the three-class thresholds themselves refuse it."""
    img = np.full((64, 64, 3), 20, np.uint8)
    img[10:34, 12:52] = 200  # 24 x 40 = 960 px
    area = contour_area_px(img, ContourConfig(method="otsu3", blur_ksize=0, morph_ksize=0))
    assert area == pytest.approx(960, rel=0.01)
    with pytest.raises(ValueError, match="grey level"):
        multi_otsu_thresholds(img[..., 0])
