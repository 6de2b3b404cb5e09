"""`haptic_env/Probe-v0`: press the knife into the phantom to a target deformation and hold it.

Each episode draws a target deformation (uniform in [target_low_pct, target_high_pct]). The agent sets
the knife's velocity; the episode succeeds when the deformation stays within `tolerance_pct` of the
target for `hold_s`, and fails when the fused force exceeds the force limit.

Action: Box(1) in [-1, 1], the tool axis's velocity set-point x v_max (23.9 mm/s); the tissue axis holds.
Observation: the 13 base entries of `haptic_env.envs.base` plus
  13 target deformation (%) / 50 - 1
  14 elapsed time / max_episode_s * 2 - 1
  15 time held within tolerance / hold_s * 2 - 1
Deformation used for reward and success: the simulation's true deformation when the backend knows it
(sim, replay of simulated runs), else the vision estimate.
Reward per step: -(|deformation - target| + gap) / 100, where gap = 100 x (distance still to travel to the
phantom's face) / (travel from the face to the end), so the reward also rises through free space where
the deformation is zero; +10 on success, -10 on a force violation, -(max(0, F - 0.8 F_limit) / F_limit)^2.
Version history: v0, first release.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces

from haptic_env.backend import AxisSetpoints, DriveMode
from haptic_env.envs.base import RigEnv


class ProbeEnv(RigEnv):
    n_task_obs = 3

    def __init__(self, target_low_pct: float = 20.0, target_high_pct: float = 90.0, tolerance_pct: float = 5.0,
                 hold_s: float = 0.3, **kwargs: Any) -> None:
        if not (0 <= target_low_pct < target_high_pct <= 100):
            raise ValueError(f"targets must satisfy 0 <= target_low_pct < target_high_pct <= 100, got "
                             f"{target_low_pct}, {target_high_pct}")
        if not (tolerance_pct > 0 and hold_s >= 0):
            raise ValueError(f"tolerance_pct={tolerance_pct} must be > 0 and hold_s={hold_s} >= 0")
        super().__init__(**kwargs)
        self.target_low_pct, self.target_high_pct = target_low_pct, target_high_pct
        self.tolerance_pct, self.hold_s = tolerance_pct, hold_s
        self.action_space = spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)

    def _task_reset(self, options: dict[str, Any]) -> None:
        if self._sample.truth is None and self._vision is None:
            raise ValueError("Probe-v0 judges the deformation by the ground truth or, without one (the real rig), by "
                             "the vision model: this backend has no ground truth, so pass a vision_model")
        target = options.get("target_pct")
        if target is not None and not (np.isscalar(target) and 0.0 <= float(target) <= 100.0):  # NaN fails too
            raise ValueError(f"options['target_pct'] must be a deformation in [0, 100] %, got {target!r}")
        self.target_pct = float(target) if target is not None else float(
            self.np_random.uniform(self.target_low_pct, self.target_high_pct))
        self.held_s = 0.0

    def deformation_pct(self) -> float:
        truth = self._sample.truth
        return truth.deformation_pct if truth is not None else self._vision_pct

    def _task_obs(self) -> np.ndarray:
        return np.array([self.target_pct / 50 - 1, self._t_s / self.max_episode_s * 2 - 1,
                         min(self.held_s / self.hold_s, 1.0) * 2 - 1 if self.hold_s > 0 else 1.0])

    def _apply_action(self, action: np.ndarray) -> AxisSetpoints:
        return AxisSetpoints(DriveMode.CYCLIC_VELOCITY, float(action[0]) * self.v_max_m_s, 0.0)

    def _reward(self, action: np.ndarray, violation: bool) -> tuple[float, bool, dict[str, Any]]:
        d = self.deformation_pct()
        err = abs(d - self.target_pct)
        within = err <= self.tolerance_pct
        self.held_s = self.held_s + self.control_period_s if within else 0.0
        success = within and self.held_s >= self.hold_s - 1e-9 and not violation  # a force violation is a failure
        force = self._est.force_N
        rig = self.rig
        x = float(self.backend.counts_to_m(self._sample.encoder_counts)[0])
        gap = 100.0 * max(0.0, rig.contact_travel_m - x) / (rig.tool_axis.travel_m - rig.contact_travel_m)
        reward = -(err + gap) / 100.0 - (max(0.0, force - 0.8 * self.force_limit_N) / self.force_limit_N) ** 2
        if success:
            reward += 10.0
        if violation:
            reward -= 10.0
        return reward, success, {"is_success": bool(success), "deformation_pct": d, "target_pct": self.target_pct}
