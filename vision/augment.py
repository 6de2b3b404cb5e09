"""Label-preserving image augmentation in OpenCV (the paper's set), seeded by a numpy Generator.

The paper augments with ratio/brightness changes, flips, rotations and colour-channel shifts. Here:
affine warp (rotation, scale, aspect ratio, translation, flips), brightness/contrast/gamma, a smooth
illumination field, per-channel colour shifts and gains, optional channel permutation, uniform noise
(of a drawn standard deviation) and blur.

Labels: the class and the deformation % are invariant to all of these. A flip *across* the knife axis
(mirror perpendicular to the knife's travel, the knife still enters from its side) gives an image the rig
can produce, so it is on by default. A flip *along* the knife axis puts the knife on the other side: the
deformation % is still the same, but the rig never shows it, so it is off by default. Areas in pixels are
not invariant: a warp scales them by `AugmentParams.area_scale` (= sx * sy); use it when the contour area
is a target.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import cv2
import numpy as np

from vision.image import check_rgb_image


@dataclass(frozen=True)
class AugmentConfig:
    """Ranges of the random augmentation. Fractions are relative; angles in degrees.

    knife_axis: image axis along which the knife travels, 'x' (horizontal) or 'y' (vertical; the top
    camera of `experiments.make_dataset` sees the knife come up from the bottom edge).
    """

    knife_axis: str = "y"
    flip_across_knife_axis_p: float = 0.5
    flip_along_knife_axis_p: float = 0.0
    warp_p: float = 0.8
    rotation_deg: float = 8.0
    scale: float = 0.08  # s ~ U(1 - scale, 1 + scale)
    aspect: float = 0.08  # aspect ratio ~ exp(U(-aspect, aspect))
    translate: float = 0.05  # fraction of the image size
    brightness: float = 0.35  # gain ~ U(1 - b, 1 + b)
    contrast: float = 0.3  # contrast about the image mean ~ U(1 - c, 1 + c)
    gamma: float = 0.3  # gamma ~ exp(U(-g, g))
    channel_shift: float = 0.08  # per-channel offset ~ U(-s, s) * 255
    channel_gain: float = 0.15  # per-channel gain ~ U(1 - g, 1 + g)
    channel_permute_p: float = 0.1
    illumination: float = 0.25  # smooth multiplicative field, amplitude
    noise_std: float = 6.0  # uniform pixel noise, its std ~ U(0, noise_std), 0-255 scale
    blur_p: float = 0.2

    def __post_init__(self) -> None:
        if self.knife_axis not in ("x", "y"):
            raise ValueError(f"knife_axis: expected 'x' or 'y', got {self.knife_axis!r}")
        for name, val in asdict(self).items():
            if name != "knife_axis" and (not np.isfinite(val) or val < 0):
                raise ValueError(f"{name}: must be a finite non-negative number, got {val!r}")
        for name in ("flip_across_knife_axis_p", "flip_along_knife_axis_p", "warp_p", "channel_permute_p",
                     "blur_p"):
            if getattr(self, name) > 1:
                raise ValueError(f"{name}: probability must be <= 1, got {getattr(self, name)}")
        if self.scale >= 1 or self.brightness >= 1 or self.contrast >= 1 or self.channel_gain >= 1:
            raise ValueError("scale, brightness, contrast and channel_gain must be < 1")

    @classmethod
    def none(cls) -> AugmentConfig:
        """No augmentation at all (identity)."""
        return cls(flip_across_knife_axis_p=0, warp_p=0, rotation_deg=0, scale=0, aspect=0, translate=0,
                   brightness=0, contrast=0, gamma=0, channel_shift=0, channel_gain=0, channel_permute_p=0,
                   illumination=0, noise_std=0, blur_p=0)


@dataclass(frozen=True)
class AugmentParams:
    """One draw of the augmentation (what was done to one image)."""

    flip_across: bool
    flip_along: bool
    warp: bool
    angle_deg: float
    sx: float
    sy: float
    tx: float  # fraction of width
    ty: float  # fraction of height
    gain: float
    contrast: float
    gamma: float
    channel_shift: tuple[float, float, float]  # 0-255 scale
    channel_gain: tuple[float, float, float]
    permutation: tuple[int, int, int]
    illumination_seed: int
    noise_std: float
    blur: bool

    @property
    def area_scale(self) -> float:
        """Factor by which pixel areas scale under the warp (flips and rotations keep area)."""
        return self.sx * self.sy if self.warp else 1.0


class Augmenter:
    """Random label-preserving augmentation; `augmenter(image, rng)` returns a new uint8 RGB image."""

    def __init__(self, config: AugmentConfig | None = None) -> None:
        self.config = config or AugmentConfig()

    def sample(self, rng: np.random.Generator) -> AugmentParams:
        """Draw one set of augmentation parameters from `rng`."""
        c = self.config
        s = rng.uniform(1 - c.scale, 1 + c.scale)
        a = np.exp(rng.uniform(-c.aspect, c.aspect))
        perm = tuple(int(i) for i in rng.permutation(3)) if rng.random() < c.channel_permute_p else (0, 1, 2)
        return AugmentParams(
            flip_across=bool(rng.random() < c.flip_across_knife_axis_p),
            flip_along=bool(rng.random() < c.flip_along_knife_axis_p),
            warp=bool(rng.random() < c.warp_p),
            angle_deg=float(rng.uniform(-c.rotation_deg, c.rotation_deg)),
            sx=float(s * np.sqrt(a)),
            sy=float(s / np.sqrt(a)),
            tx=float(rng.uniform(-c.translate, c.translate)),
            ty=float(rng.uniform(-c.translate, c.translate)),
            gain=float(rng.uniform(1 - c.brightness, 1 + c.brightness)),
            contrast=float(rng.uniform(1 - c.contrast, 1 + c.contrast)),
            gamma=float(np.exp(rng.uniform(-c.gamma, c.gamma))),
            channel_shift=tuple(float(v) for v in rng.uniform(-c.channel_shift, c.channel_shift, 3) * 255),
            channel_gain=tuple(float(v) for v in rng.uniform(1 - c.channel_gain, 1 + c.channel_gain, 3)),
            permutation=perm,  # type: ignore[arg-type]
            illumination_seed=int(rng.integers(0, 2**31 - 1)),
            noise_std=float(rng.uniform(0, c.noise_std)),
            blur=bool(rng.random() < c.blur_p),
        )

    def apply(self, image: np.ndarray, params: AugmentParams) -> np.ndarray:
        """Apply one draw of parameters to an RGB uint8 image (H, W, 3); returns a new array."""
        check_rgb_image(image)
        img = self._geometric(image, params)
        return self._photometric(img, params)

    def __call__(self, image: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        return self.apply(image, self.sample(rng))

    def augment_batch(self, images: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Augment every image of a uint8 batch (N, H, W, 3) independently."""
        return np.stack([self(img, rng) for img in images])

    # --- stages -----------------------------------------------------------------------------------
    def _geometric(self, image: np.ndarray, p: AugmentParams) -> np.ndarray:
        x_axis = self.config.knife_axis == "x"
        img = image
        # flip across the knife axis mirrors the coordinate perpendicular to the knife travel
        if p.flip_across:
            img = cv2.flip(img, 0 if x_axis else 1)
        if p.flip_along:
            img = cv2.flip(img, 1 if x_axis else 0)
        if not p.warp:
            return np.ascontiguousarray(img)
        h, w = img.shape[:2]
        cx, cy = (w - 1) / 2.0, (h - 1) / 2.0
        th = np.deg2rad(p.angle_deg)
        rot = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
        lin = rot @ np.diag([p.sx, p.sy])
        centre = np.array([cx, cy])
        offset = centre - lin @ centre + np.array([p.tx * w, p.ty * h])
        m = np.hstack([lin, offset[:, None]]).astype(np.float64)
        return cv2.warpAffine(img, m, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)

    def _photometric(self, image: np.ndarray, p: AugmentParams) -> np.ndarray:
        # Contrast about the mean, brightness gain, channel gains and shifts are folded into one
        # per-channel affine map (cv2.transform), the gamma into a 256-entry look-up table, and the
        # noise is uniform with the drawn std (several times cheaper to draw than Gaussian): about
        # 0.1 ms per 64 x 64 image, so augmentation does not dominate a training epoch.
        c = self.config
        x = image[..., list(p.permutation)] if p.permutation != (0, 1, 2) else image
        mean = float(np.mean(cv2.mean(x)[:3]))
        ch_gain = p.gain * np.asarray(p.channel_gain)
        gains = p.contrast * ch_gain
        offsets = mean * (1.0 - p.contrast) * ch_gain + np.asarray(p.channel_shift)
        m = np.hstack([np.diag(gains), offsets[:, None]]).astype(np.float32)
        if c.illumination > 0:
            # smooth multiplicative field: a 3x3 random grid upsampled bicubically
            g = np.random.default_rng(p.illumination_seed).uniform(-1, 1, (3, 3)).astype(np.float32)
            g = cv2.resize(g, (x.shape[1], x.shape[0]), interpolation=cv2.INTER_CUBIC)
            field = 1.0 + c.illumination * g
            y = cv2.multiply(cv2.transform(x.astype(np.float32), m), cv2.merge([field, field, field]))
            out = np.clip(y + 0.5, 0, 255).astype(np.uint8)
        else:
            out = cv2.transform(np.ascontiguousarray(x), m)  # uint8 in, saturated uint8 out
        if abs(p.gamma - 1.0) > 1e-6:
            lut = np.clip(255.0 * (np.arange(256) / 255.0) ** p.gamma + 0.5, 0, 255).astype(np.uint8)
            out = cv2.LUT(out, lut)
        if p.blur:
            out = cv2.GaussianBlur(out, (3, 3), 0)
        if p.noise_std > 0:
            rng = np.random.default_rng(p.illumination_seed + 1)
            half_width = np.float32(np.sqrt(3.0) * p.noise_std)  # U(-w, w) has std w / sqrt(3)
            noise = (rng.random(out.shape, dtype=np.float32) * 2 - 1) * half_width
            out = np.clip(out + noise + 0.5, 0, 255).astype(np.uint8)
        return np.ascontiguousarray(out)
