"""Calibration fitted on validation data: temperature scaling of the classifier, and maps from the four
class probabilities to a continuous deformation (%) better than the paper's linear weighting.

Temperature scaling (Guo et al. 2017): probabilities softmax(logits / T), T > 0 minimising the validation
negative log-likelihood; it does not change the top-1 class.

`ProbabilityToDeformationMap` (the supplement notes that linear weighting of levels by probability is
imprecise):
* 'isotonic': a monotone map of the expected level sum_i p_i L_i (scipy isotonic regression);
* 'loglinear': pct = b + w . log p on the log-probabilities (ridge least squares), clipped to 0-100.
  Log-probabilities are the logits / T up to a common shift, so they keep the information in the small
  probabilities that the expected level flattens when the classifier is confident;
* 'piecewise_loglinear': one such ridge model per top-1 class (the global one for a class with too few
  validation samples): the logits of the neighbouring classes tell where inside its class an image lies.
`select_probability_map` picks the kind (and ridge strength) by cross-validation on the validation set.
Probabilities are float64 from `softmax_probs`; log p is exact down to p = 1e-300 (log p = -690.8) and
floored there (`P_MIN`).
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import isotonic_regression, minimize_scalar
from scipy.special import log_softmax, softmax

from vision.classes import LEVELS_PCT

P_MIN = 1e-300  # floor of the probabilities whose logs are features (float64 underflows below ~1e-308)
LOG_P_MIN = float(np.log(P_MIN))  # -690.8: the features' floor


def softmax_probs(logits: np.ndarray, temperature: float = 1.0) -> np.ndarray:
    """softmax(logits / T) along the last axis; logits (N, C) or (C,)."""
    if not np.isfinite(temperature) or temperature <= 0:
        raise ValueError(f"temperature: must be positive, got {temperature}")
    return softmax(np.asarray(logits, dtype=float) / temperature, axis=-1)


def fit_temperature(
    logits: np.ndarray, labels: np.ndarray, bounds: tuple[float, float] = (0.05, 20.0)
) -> float:
    """Temperature T minimising the mean NLL of softmax(logits / T) on (validation) data."""
    z = np.asarray(logits, dtype=float)
    y = np.asarray(labels)
    if z.ndim != 2 or y.shape != (z.shape[0],):
        raise ValueError(f"logits (N, C) and labels (N,) expected, got {z.shape}, {y.shape}")

    def nll(log_t: float) -> float:
        return float(-np.mean(log_softmax(z / np.exp(log_t), axis=1)[np.arange(y.size), y]))

    res = minimize_scalar(nll, bounds=(np.log(bounds[0]), np.log(bounds[1])), method="bounded",
                          options={"xatol": 1e-4})
    return float(np.exp(res.x))


def _log_p_features(probs: np.ndarray) -> np.ndarray:
    return np.log(np.clip(np.asarray(probs, dtype=float), P_MIN, 1.0))


def _ridge(f: np.ndarray, y: np.ndarray, l2: float) -> dict:
    """Ridge regression of y on standardised features f (intercept not penalised)."""
    mu, sd = f.mean(0), np.maximum(f.std(0), 1e-6)
    x = np.hstack([np.ones((f.shape[0], 1)), (f - mu) / sd])
    reg = l2 * f.shape[0] * np.eye(x.shape[1])
    reg[0, 0] = 0.0
    theta = np.linalg.lstsq(x.T @ x + reg, x.T @ y, rcond=None)[0]
    return {"bias": float(theta[0]), "weights": theta[1:].tolist(), "feature_mean": mu.tolist(),
            "feature_std": sd.tolist()}


def _ridge_predict(model: dict, f: np.ndarray) -> np.ndarray:
    x = (f - np.asarray(model["feature_mean"])) / np.asarray(model["feature_std"])
    return model["bias"] + x @ np.asarray(model["weights"])


class ProbabilityToDeformationMap:
    """Fitted map from class probabilities (N, 4) to deformation (%), 0-100. See module docstring."""

    KINDS = ("isotonic", "loglinear", "piecewise_loglinear")

    def __init__(self, kind: str, params: dict, levels_pct: tuple[float, ...] = LEVELS_PCT) -> None:
        if kind not in self.KINDS:
            raise ValueError(f"kind: expected one of {self.KINDS}, got {kind!r}")
        self.kind = kind
        self.params = params
        self.levels_pct = tuple(float(v) for v in levels_pct)

    @classmethod
    def fit(
        cls,
        probs: np.ndarray,
        deformation_pct: np.ndarray,
        kind: str = "piecewise_loglinear",
        l2: float = 1e-3,
        levels_pct: tuple[float, ...] = LEVELS_PCT,
    ) -> ProbabilityToDeformationMap:
        """Fit on probabilities (N, 4) and true deformations (N,) in %."""
        p = np.asarray(probs, dtype=float)
        y = np.asarray(deformation_pct, dtype=float)
        if p.ndim != 2 or p.shape[1] != len(levels_pct) or y.shape != (p.shape[0],) or y.size < 2:
            raise ValueError(f"probs (N, {len(levels_pct)}) and deformation_pct (N,) expected, "
                             f"got {p.shape}, {y.shape}")
        if kind == "isotonic":
            e = p @ np.asarray(levels_pct)
            order = np.argsort(e, kind="stable")
            fitted = isotonic_regression(y[order], increasing=True).x
            xs, inverse = np.unique(e[order], return_inverse=True)
            ys = np.bincount(inverse, weights=fitted) / np.bincount(inverse)
            return cls("isotonic", {"x": xs.tolist(), "y": ys.tolist()}, levels_pct)
        if kind not in ("loglinear", "piecewise_loglinear"):
            raise ValueError(f"kind: expected one of {cls.KINDS}, got {kind!r}")
        f = _log_p_features(p)
        params = {"global": _ridge(f, y, l2), "l2": l2}
        if kind == "piecewise_loglinear":
            top = p.argmax(axis=1)
            min_n = 2 * (f.shape[1] + 1)
            params["per_class"] = [_ridge(f[top == c], y[top == c], l2) if np.sum(top == c) >= min_n else None
                                   for c in range(p.shape[1])]
        return cls(kind, params, levels_pct)

    def __call__(self, probs: np.ndarray) -> np.ndarray | float:
        p = np.asarray(probs, dtype=float)
        single = p.ndim == 1
        p = np.atleast_2d(p)
        if p.shape[1] != len(self.levels_pct):
            raise ValueError(f"probs: expected {len(self.levels_pct)} classes, got shape {p.shape}")
        if self.kind == "isotonic":
            out = np.interp(p @ np.asarray(self.levels_pct), self.params["x"], self.params["y"])
        else:
            f = _log_p_features(p)
            out = _ridge_predict(self.params["global"], f)
            if self.kind == "piecewise_loglinear":
                top = p.argmax(axis=1)
                for c, model in enumerate(self.params["per_class"]):
                    sel = top == c
                    if model is not None and sel.any():
                        out[sel] = _ridge_predict(model, f[sel])
        out = np.clip(out, 0.0, 100.0)
        return float(out[0]) if single else out

    def to_dict(self) -> dict:
        return {"kind": self.kind, "params": self.params, "levels_pct": list(self.levels_pct)}

    @classmethod
    def from_dict(cls, d: dict) -> ProbabilityToDeformationMap:
        return cls(d["kind"], d["params"], tuple(d["levels_pct"]))


#: candidates tried by `select_probability_map`: (kind, ridge strength)
MAP_CANDIDATES: tuple[tuple[str, float], ...] = (
    ("isotonic", 0.0), ("loglinear", 1e-3), ("piecewise_loglinear", 1e-4), ("piecewise_loglinear", 1e-3),
    ("piecewise_loglinear", 1e-2))


def select_probability_map(
    probs: np.ndarray, deformation_pct: np.ndarray, seed: int = 0, n_folds: int = 3
) -> tuple[ProbabilityToDeformationMap, dict[str, float]]:
    """Choose the map (kind, ridge strength) by k-fold cross-validated RMSE (%) on (validation) data and
    refit it on all of it. Returns the map and the cross-validated RMSE of every candidate."""
    p = np.asarray(probs, dtype=float)
    y = np.asarray(deformation_pct, dtype=float)
    folds = np.random.default_rng(seed).permutation(y.size) % n_folds
    scores: dict[str, float] = {}
    for kind, l2 in MAP_CANDIDATES:
        err = []
        for k in range(n_folds):
            tr, te = folds != k, folds == k
            if tr.sum() < 2 or te.sum() < 1:
                continue
            m = ProbabilityToDeformationMap.fit(p[tr], y[tr], kind=kind, l2=l2)
            err.append((m(p[te]) - y[te]) ** 2)
        name = kind if kind == "isotonic" else f"{kind}(l2={l2:g})"
        scores[name] = float(np.sqrt(np.mean(np.concatenate(err)))) if err else float("inf")
    best = min(scores, key=scores.__getitem__)
    kind, l2 = MAP_CANDIDATES[list(scores).index(best)]
    return ProbabilityToDeformationMap.fit(p, y, kind=kind, l2=l2), scores
