"""Scripted baseline for Probe-v0: a force-limited proportional controller on the deformation error.

velocity = clip(gain * (target - deformation) / 100, -1, 1), scaled down linearly to zero as the fused
force approaches 90 % of the limit (an admittance-like force limit), reversed beyond it.
"""

from __future__ import annotations

import numpy as np

from controllers import PID


class ProbeBaseline:
    """Acts on a ProbeEnv's observation (its documented scaling) and the deformation it is judged on."""

    #: what it reads beyond the policy's observation (written into evaluate_policy's summary)
    observes = ("the deformation the episode is judged on: the simulation's true deformation where the backend "
                "knows it (privileged: the policy sees the vision estimate), the fused force")

    def __init__(self, gain: float = 8.0, force_margin: float = 0.9) -> None:
        self.pid = PID(kp=gain, output_limit=1.0)
        self.force_margin = force_margin

    def act(self, env) -> np.ndarray:
        base = env.unwrapped
        err = (base.target_pct - base.deformation_pct()) / 100.0
        v = self.pid.update(err)
        force_frac = base._est.force_N / base.force_limit_N
        if force_frac > self.force_margin:
            v = min(v, -0.2)
        elif force_frac > 0.7 and v > 0:
            v *= (self.force_margin - force_frac) / (self.force_margin - 0.7)
        return np.array([v], dtype=np.float32)
