"""Classical contour baseline: segment the phantom, find its outline, measure its area, map area to %.

Pipeline: one channel of the RGB image (grey, HSV saturation or value, ...), Gaussian blur, a threshold,
morphological opening/closing, `cv2.findContours`, the largest external contour, and its area as the
number of pixels inside it (holes filled). Thresholds: 'otsu' (2 classes), 'otsu3' (3 classes keeping
the brightest: the phantom apart from a grey knife and a dark table; on a two-level image it cuts the
blurred edge above half-way), 'canny' (edges closed and filled, half of the edge-pixel ring counted).

Why pixel count and not `cv2.contourArea`: the polygon through boundary pixel centres under-counts a
filled w x h rectangle as (w-1)(h-1), i.e. by about half the perimeter; the pixel count is w*h.

`AreaToDeformationMap` maps the area to deformation % through the relative area loss
1 - area / reference_area (reference = undeformed phantom): a linear fit or a monotone (isotonic) fit.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import cv2
import numpy as np
from scipy.optimize import isotonic_regression

from vision.image import check_rgb_image

CHANNELS = ("gray", "saturation", "value", "red", "green", "blue", "lab_l")
METHODS = ("otsu", "otsu3", "canny")


@dataclass(frozen=True)
class ContourConfig:
    """How the phantom is segmented.

    channel: one of CHANNELS. method: 'otsu' (2 classes), 'otsu3' (3 classes, keep the top one), 'canny'.
    phantom_bright: the phantom is brighter than its surroundings in that channel (else darker).
    blur_ksize: odd Gaussian kernel (px), 0 = none. morph_ksize: opening/closing kernel (px), 0 = none.
    """

    channel: str = "gray"
    method: str = "otsu3"
    phantom_bright: bool = True
    blur_ksize: int = 3
    morph_ksize: int = 3

    def __post_init__(self) -> None:
        if self.channel not in CHANNELS:
            raise ValueError(f"channel: expected one of {CHANNELS}, got {self.channel!r}")
        if self.method not in METHODS:
            raise ValueError(f"method: expected one of {METHODS}, got {self.method!r}")
        if self.blur_ksize < 0 or (self.blur_ksize and self.blur_ksize % 2 == 0):
            raise ValueError(f"blur_ksize: must be 0 or an odd positive integer, got {self.blur_ksize}")
        if self.morph_ksize < 0:
            raise ValueError(f"morph_ksize: must be >= 0, got {self.morph_ksize}")

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> ContourConfig:
        return cls(**d)


@dataclass(frozen=True)
class ContourResult:
    """Largest phantom contour: area_px (pixels inside, holes filled), contour (K, 1, 2) int32, mask."""

    area_px: float
    contour: np.ndarray | None
    mask: np.ndarray


def extract_channel(image: np.ndarray, channel: str) -> np.ndarray:
    """One uint8 channel (H, W) of an RGB uint8 image."""
    check_rgb_image(image)
    if channel == "gray":
        return cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
    if channel in ("saturation", "value"):
        hsv = cv2.cvtColor(image, cv2.COLOR_RGB2HSV)
        return np.ascontiguousarray(hsv[..., 1 if channel == "saturation" else 2])
    if channel == "lab_l":
        return np.ascontiguousarray(cv2.cvtColor(image, cv2.COLOR_RGB2LAB)[..., 0])
    if channel in ("red", "green", "blue"):
        return np.ascontiguousarray(image[..., ("red", "green", "blue").index(channel)])
    raise ValueError(f"channel: expected one of {CHANNELS}, got {channel!r}")


def multi_otsu_thresholds(gray: np.ndarray) -> tuple[int, int]:
    """Two thresholds (t1 < t2) splitting a uint8 image into 3 classes by maximal between-class variance.

    Hand-written because OpenCV's Otsu is 2-class only (and scikit-image is not a dependency); an
    exhaustive search over the 256-bin histogram with cumulative sums, O(256^2).
    """
    hist = np.bincount(gray.ravel(), minlength=256).astype(np.float64)
    p = hist / hist.sum()
    levels = np.arange(256, dtype=np.float64)
    w = np.cumsum(p)  # P(v <= t)
    m = np.cumsum(p * levels)
    mt = m[-1]
    t1, t2 = np.meshgrid(np.arange(256), np.arange(256), indexing="ij")
    valid = t1 < t2
    w0 = w[t1]
    w1 = w[t2] - w[t1]
    w2 = 1.0 - w[t2]
    m0 = m[t1]
    m1 = m[t2] - m[t1]
    m2 = mt - m[t2]
    with np.errstate(divide="ignore", invalid="ignore"):
        var = m0**2 / w0 + m1**2 / w1 + m2**2 / w2
    var = np.where(valid & (w0 > 0) & (w1 > 0) & (w2 > 0), var, -np.inf)
    i, j = np.unravel_index(int(np.argmax(var)), var.shape)
    if not np.isfinite(var[i, j]):
        raise ValueError(f"multi_otsu_thresholds: the image has {int(np.count_nonzero(hist))} grey level(s); "
                         "three classes need at least three")
    return int(i), int(j)


def segment_phantom(image: np.ndarray, config: ContourConfig | None = None) -> np.ndarray:
    """Binary mask (H, W) uint8 {0, 255} of the phantom candidate pixels."""
    cfg = config or ContourConfig()
    ch = extract_channel(image, cfg.channel)
    if not cfg.phantom_bright:
        ch = 255 - ch
    if cfg.blur_ksize:
        ch = cv2.GaussianBlur(ch, (cfg.blur_ksize, cfg.blur_ksize), 0)
    if cfg.method == "otsu":
        _, mask = cv2.threshold(ch, 0, 255, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
    elif cfg.method == "otsu3" and np.count_nonzero(np.bincount(ch.ravel(), minlength=256)) >= 3:
        _, t2 = multi_otsu_thresholds(ch)
        mask = np.where(ch > t2, 255, 0).astype(np.uint8)
    elif cfg.method == "otsu3":  # two grey levels (an unblurred synthetic frame): the two-class split is the split
        _, mask = cv2.threshold(ch, 0, 255, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
    else:
        hi, _ = cv2.threshold(ch, 0, 255, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
        edges = cv2.Canny(ch, 0.5 * hi, hi)
        edges = cv2.dilate(edges, np.ones((3, 3), np.uint8))
        contours, _ = cv2.findContours(edges, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        mask = np.zeros_like(ch)
        if contours:
            cv2.drawContours(mask, [max(contours, key=cv2.contourArea)], -1, 255, thickness=cv2.FILLED)
            mask = cv2.erode(mask, np.ones((3, 3), np.uint8))  # back to the edge-pixel line
    if cfg.morph_ksize:
        k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (cfg.morph_ksize, cfg.morph_ksize))
        mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, k)
        mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, k)
    return mask


def largest_contour(mask: np.ndarray, boundary_on_edge: bool = False) -> ContourResult:
    """Largest external contour of a binary mask and the pixel count of its filled interior.

    boundary_on_edge: the mask's outer pixel ring lies *on* the object's edge (Canny edge pixels fall on
    either side of it), so half of that ring is counted (area = pixels - ring / 2).
    """
    if mask.ndim != 2:
        raise ValueError(f"mask: expected a 2-D array, got shape {mask.shape}")
    m = (mask > 0).astype(np.uint8) * 255
    contours, _ = cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    if not contours:
        return ContourResult(area_px=0.0, contour=None, mask=np.zeros_like(m))
    best = max(contours, key=cv2.contourArea)
    filled = np.zeros_like(m)
    cv2.drawContours(filled, [best], -1, 255, thickness=cv2.FILLED)
    area = float(cv2.countNonZero(filled))
    if boundary_on_edge:
        ring = area - cv2.countNonZero(cv2.erode(filled, np.ones((3, 3), np.uint8)))
        area -= 0.5 * ring
    return ContourResult(area_px=area, contour=best, mask=filled)


def phantom_contour(image: np.ndarray, config: ContourConfig | None = None) -> ContourResult:
    """Segment the phantom in an RGB uint8 image and return its largest contour and area (px)."""
    cfg = config or ContourConfig()
    return largest_contour(segment_phantom(image, cfg), boundary_on_edge=cfg.method == "canny")


def contour_area_px(image: np.ndarray, config: ContourConfig | None = None) -> float:
    """Area (pixels) enclosed by the phantom's outer contour in an RGB uint8 image (H, W, 3)."""
    return phantom_contour(image, config).area_px


def contour_areas_px(images: np.ndarray, config: ContourConfig | None = None) -> np.ndarray:
    """Contour area (px) of every image of a batch (N, H, W, 3)."""
    return np.array([contour_area_px(img, config) for img in images], dtype=float)


class AreaToDeformationMap:
    """Fitted map from contour area (px) to deformation (%), through r = 1 - area / reference_area_px.

    kind 'linear': pct = slope * r + intercept (least squares); 'isotonic': a monotone non-decreasing
    piecewise-linear map of r (scipy isotonic regression, flat beyond the data). Output clipped to 0-100.
    """

    KINDS = ("linear", "isotonic")

    def __init__(self, reference_area_px: float, kind: str = "linear", params: dict | None = None) -> None:
        if kind not in self.KINDS:
            raise ValueError(f"kind: expected one of {self.KINDS}, got {kind!r}")
        if not np.isfinite(reference_area_px) or reference_area_px <= 0:
            raise ValueError(f"reference_area_px: must be positive, got {reference_area_px}")
        self.reference_area_px = float(reference_area_px)
        self.kind = kind
        self.params = params or {}

    @classmethod
    def fit(
        cls,
        area_px: np.ndarray,
        deformation_pct: np.ndarray,
        reference_area_px: float | None = None,
        kind: str = "linear",
    ) -> AreaToDeformationMap:
        """Fit on areas (px) and true deformations (%). reference_area_px defaults to the median area of
        the undeformed samples (deformation < 0.5 %)."""
        a = np.asarray(area_px, dtype=float).ravel()
        y = np.asarray(deformation_pct, dtype=float).ravel()
        if a.shape != y.shape or a.size < 2:
            raise ValueError(f"area_px, deformation_pct: need equal lengths >= 2, got {a.shape}, {y.shape}")
        if reference_area_px is None:
            undeformed = a[y < 0.5]
            if undeformed.size == 0:
                raise ValueError("reference_area_px: no undeformed sample (deformation < 0.5 %); pass it")
            reference_area_px = float(np.median(undeformed))
        m = cls(reference_area_px, kind)
        r = m.relative_area_loss(a)
        if kind == "linear":
            slope, intercept = np.polyfit(r, y, 1)
            m.params = {"slope": float(slope), "intercept": float(intercept)}
        else:
            order = np.argsort(r, kind="stable")
            fitted = isotonic_regression(y[order], increasing=True).x
            xs, inverse = np.unique(r[order], return_inverse=True)
            # tied r get the mean of their fitted values (still non-decreasing)
            ys = np.bincount(inverse, weights=fitted) / np.bincount(inverse)
            m.params = {"x": xs.tolist(), "y": ys.tolist()}
        return m

    def relative_area_loss(self, area_px: np.ndarray | float) -> np.ndarray:
        """1 - area / reference area (0 undeformed, larger = more deformed)."""
        return 1.0 - np.asarray(area_px, dtype=float) / self.reference_area_px

    def __call__(self, area_px: np.ndarray | float) -> np.ndarray | float:
        r = self.relative_area_loss(area_px)
        if self.kind == "linear":
            out = self.params["slope"] * r + self.params["intercept"]
        else:
            out = np.interp(r, self.params["x"], self.params["y"])
        out = np.clip(out, 0.0, 100.0)
        return float(out) if np.ndim(out) == 0 else out

    def to_dict(self) -> dict:
        return {"reference_area_px": self.reference_area_px, "kind": self.kind, "params": self.params}

    @classmethod
    def from_dict(cls, d: dict) -> AreaToDeformationMap:
        return cls(d["reference_area_px"], d["kind"], d["params"])
