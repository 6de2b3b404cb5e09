"""A scripted sparse-scan demonstrator for Palpate-v0 that acts on the observation vector alone.

It probes three places along the tissue axis (`places_mm`, default -4, 0, +4 mm of the phantom's
centre), each to `depth_mm` of indentation, and then declares an inclusion at the stiffest probe when
the stiffest probe's estimate exceeds the softest one's by `ratio` (the observation's stiffness contrast),
else "none". Three probes 4 mm
apart cover the [-5, 5] mm range of inclusion places: an inclusion midway between two probes stiffens
both (about 1.5x, against 1.10-1.14x between probes of a phantom without inclusion), and the probe
declared lies within the success tolerance (half the inclusion's width plus 1 mm = 3 mm).

Why it reads only the observation: it is the teacher of the behaviour-cloning warm start of PPO
(`experiments.train_policy`, the `[ppo.pretrain]` table of agents.toml), and a memoryless teacher
that sees what the policy sees can be imitated exactly by a memoryless policy. The phase of a probe
(pressing or retracting) is read from the sign of the tool velocity; the place to probe next from the
probe count (a probe is counted at its first contact); the decision comes as soon as the last probe's
stiffness is known (the count of finished probes), so a phantom without inclusion is declared from inside
the tissue, without waiting for the retraction.
"""

from __future__ import annotations

import numpy as np

from haptic_env.envs.base import proportional_action, velocity_scale_m_s
from haptic_env.envs.palpate.env import LOCATION_SCALE_M, PROBE_COUNT_SCALE
from haptic_env.params import RigParams

# the observation's entries this demonstrator reads (see haptic_env/envs/base.py and palpate/env.py)
_TOOL, _TISSUE, _TOOL_V, _PROBES, _K_MAX_AT, _CONTRAST, _FINISHED = 0, 1, 2, 13, 16, 18, 19


class SparseScanDemonstrator:
    """Three probes and a declaration, from the observation alone.

    Args:
        rig: the rig's parameters (travel, contact point, v_max).
        places_mm: phantom coordinates to probe (mm), in order.
        depth_mm: indentation of each probe (mm).
        ratio: stiffest / softest probe ratio above which an inclusion is declared.
        clearance_mm: height above the phantom's face at which the knife moves sideways (mm).
        align_mm: lateral tolerance before pressing or declaring (mm).
    """

    def __init__(self, rig: RigParams | None = None, places_mm: tuple[float, ...] = (-4.0, 0.0, 4.0),
                 depth_mm: float = 9.0, ratio: float = 1.25, clearance_mm: float = 1.5, align_mm: float = 0.3,
                 gain: float = 60.0) -> None:
        if not places_mm:
            raise ValueError("places_mm must name at least one place")
        if not (depth_mm > 0 and ratio > 1 and clearance_mm > 0 and align_mm > 0):
            raise ValueError(f"depth_mm={depth_mm}, clearance_mm={clearance_mm}, align_mm={align_mm} must be "
                             f"positive and ratio={ratio} above 1")
        rig = rig if rig is not None else RigParams()
        self.places_m = np.asarray(places_mm, dtype=float) * 1e-3
        self.tool_travel_m = rig.tool_axis.travel_m
        self.half_tissue_m = rig.tissue_axis.travel_m / 2
        self.v_max_m_s = velocity_scale_m_s(rig)
        self.depth_target_m = rig.contact_travel_m + depth_mm * 1e-3
        self.safe_m = rig.contact_travel_m - clearance_mm * 1e-3
        self.ratio, self.align_m, self.gain = ratio, align_mm * 1e-3, gain

    def _p(self, err_m: float) -> float:
        """Proportional velocity action toward a position error (m), saturated to [-1, 1]."""
        return proportional_action(err_m, self.gain, self.v_max_m_s)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """The action (4 values in [-1, 1]) for one Palpate-v0 state observation."""
        o = np.asarray(obs, dtype=float)
        tool = (o[_TOOL] + 1) / 2 * self.tool_travel_m
        y = -o[_TISSUE] * self.half_tissue_m  # knife's phantom coordinate = minus the tissue position
        probes = int(round((o[_PROBES] + 1) / 2 * PROBE_COUNT_SCALE))
        finished = int(round((o[_FINISHED] + 1) / 2 * PROBE_COUNT_SCALE))
        inside = tool > self.safe_m + 3e-4
        hold = self._p(self.safe_m - tool)
        if finished >= len(self.places_m):  # the scan is over: decide
            present = o[_CONTRAST] > self.ratio - 1.0
            if not present:
                return np.array([0.0, 0.0, 1.0, -1.0], np.float32)
            if inside:  # leave the tissue before moving sideways
                return np.array([-1.0, 0.0, -1.0, -1.0], np.float32)
            err = o[_K_MAX_AT] * LOCATION_SCALE_M - y
            if abs(err) > self.align_m:
                return np.array([hold, -self._p(err), -1.0, -1.0], np.float32)
            return np.array([0.0, 0.0, 1.0, 1.0], np.float32)
        if inside:  # inside a probe: press to depth, then retract to the safe height
            pressing = o[_TOOL_V] > -0.05 and tool < self.depth_target_m
            return np.array([1.0 if pressing else -1.0, 0.0, -1.0, -1.0], np.float32)
        err = self.places_m[min(probes, len(self.places_m) - 1)] - y
        if abs(err) > self.align_m:
            return np.array([hold, -self._p(err), -1.0, -1.0], np.float32)
        return np.array([1.0, 0.0, -1.0, -1.0], np.float32)
