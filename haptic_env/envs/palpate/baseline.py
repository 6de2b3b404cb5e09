"""Scripted baseline for Palpate-v0: a raster scan with the stiffness estimator.

Probes the phantom at evenly spaced places along the tissue axis (`spacing_mm`), each to `depth_mm` of
indentation, and reads the online stiffness estimate of every probe. An inclusion is declared at the
stiffest place when its stiffness exceeds the median of the scan by `ratio` (else "none").
Moves are proportional position control through the env's velocity actions.
"""

from __future__ import annotations

import math

import numpy as np

from haptic_env.envs.base import proportional_action


class PalpateBaseline:
    #: what it reads (written into evaluate_policy's summary): what the rig measures, no ground truth
    observes = "the encoder positions, the knife's place on the phantom and the online stiffness estimate"

    def __init__(self, spacing_mm: float = 2.0, extent_mm: float = 6.0, depth_mm: float = 9.0, ratio: float = 1.2,
                 retract_mm: float = 8.0, gain: float = 60.0) -> None:
        self.places_m = np.arange(-extent_mm, extent_mm + 1e-9, spacing_mm) * 1e-3
        self.depth_m, self.ratio, self.retract_m, self.gain = depth_mm * 1e-3, ratio, retract_mm * 1e-3, gain
        self.reset()

    def reset(self) -> None:
        self.i = 0
        self.phase = "move"
        self.k: list[float] = []
        self._k_probe = math.nan

    def act(self, env) -> np.ndarray:
        base = env.unwrapped
        rig = base.rig
        v_max, gain = base.v_max_m_s, self.gain

        def p(err_m: float) -> float:
            return proportional_action(err_m, gain, v_max)

        tool = float(base.backend.counts_to_m(base.latest_sample.encoder_counts)[0])
        y = base.knife_phantom_y_m()
        e = base._est
        if self.i >= len(self.places_m):
            k = np.array(self.k)
            ok = np.isfinite(k)
            if ok.sum() >= 2:
                j = int(np.nanargmax(np.where(ok, k, -np.inf)))
                present = k[j] > self.ratio * np.median(k[ok])
                target_y = self.places_m[j]
            else:
                present, target_y = False, y
            if abs(target_y - y) > 2e-4:  # move the knife over the place to declare
                return np.array([p(self.retract_m - tool), -p(target_y - y), 0.0, 0.0], np.float32)
            return np.array([0.0, 0.0, 1.0, 1.0 if present else -1.0], np.float32)
        place = self.places_m[self.i]
        if self.phase == "move":
            if abs(place - y) < 1e-4 and tool < rig.contact_travel_m - 1e-3:
                self.phase = "probe"
                self._k_probe = math.nan
            return np.array([p(self.retract_m - tool), -p(place - y), 0.0, 0.0], np.float32)
        if self.phase == "probe":
            if e.in_contact and math.isfinite(e.stiffness_N_m):
                self._k_probe = e.stiffness_N_m  # the estimate at the end of the loading
            target = rig.contact_travel_m + self.depth_m
            if tool >= target - 5e-5:
                self.phase = "retract"
            return np.array([p(target - tool + 1e-3), 0.0, 0.0, 0.0], np.float32)
        # retract
        if tool <= self.retract_m + 2e-4:
            self.k.append(self._k_probe)
            self.i += 1
            self.phase = "move"
        return np.array([p(self.retract_m - tool), 0.0, 0.0, 0.0], np.float32)
