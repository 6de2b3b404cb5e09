"""Stochastic observation and action delays, with the action history appended to the observation.

gymnasium's own `DelayObservation` delays observations only, by a fixed number of steps; a delayed
teleoperation or networked controller needs both directions, with jitter, seeded.
"""

from __future__ import annotations

import math
from collections import deque
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces


class StochasticDelay(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Delay actions and observations by a random whole number of env steps, drawn per step.

    obs_delay, action_delay: (low, high) inclusive ranges, in `unit` ("steps" or "ms"; milliseconds
        are converted with the env's `control_period_s` and rounded up to whole steps, since a packet
        can only be used at a step boundary). (d, d) is a constant delay of exactly d.
    history: how many of the agent's last actions to append to the observation (default: enough to
        cover the longest action delay plus the longest observation delay).
    seed: seeds the delays' generator; `reset(seed=...)` reseeds it from that seed.
    Delivery: at each step the env gets the newest action that has arrived; if none has, it keeps the
    last one it got (at the start, `neutral_action`, zeros by default). The agent sees the newest
    observation that has arrived (an older packet never overtakes a newer one). Rewards and
    terminations are not delayed. `info["action_delay_steps"]` and `info["obs_delay_steps"]` give the
    delays of the packets used this step.
    """

    def __init__(self, env: gym.Env, obs_delay: tuple[float, float] = (0, 0),
                 action_delay: tuple[float, float] = (0, 0), unit: str = "steps", history: int | None = None,
                 seed: int | None = None, neutral_action: np.ndarray | None = None) -> None:
        gym.utils.RecordConstructorArgs.__init__(self, obs_delay=obs_delay, action_delay=action_delay, unit=unit,
                                                 history=history, seed=seed, neutral_action=neutral_action)
        gym.Wrapper.__init__(self, env)
        if unit not in ("steps", "ms"):
            raise ValueError(f"unit must be 'steps' or 'ms', got {unit!r}")
        if not isinstance(env.action_space, spaces.Box):
            raise TypeError(f"StochasticDelay needs a Box action space, got {env.action_space}")
        period_ms = getattr(env.unwrapped, "control_period_s", None)
        if unit == "ms" and period_ms is None:
            raise ValueError("unit='ms' needs an env with a control_period_s attribute")
        self.period_ms = None if period_ms is None else period_ms * 1e3
        self.obs_delay = self._check_range("obs_delay", obs_delay)
        self.action_delay = self._check_range("action_delay", action_delay)
        if unit == "steps":
            for name, rng in (("obs_delay", self.obs_delay), ("action_delay", self.action_delay)):
                if any(v != int(v) for v in rng):
                    raise ValueError(f"{name} in steps must be whole numbers, got {rng!r} (or pass unit='ms')")
        self.unit = unit
        max_steps = self._to_steps(self.obs_delay[1]) + self._to_steps(self.action_delay[1])
        self.history = int(history) if history is not None else max(1, max_steps)
        if self.history < 0:
            raise ValueError(f"history must be >= 0, got {history!r}")
        self.neutral_action = (np.zeros(env.action_space.shape, dtype=env.action_space.dtype)
                               if neutral_action is None else np.asarray(neutral_action, dtype=env.action_space.dtype))
        self._rng = np.random.default_rng(seed)
        a = env.action_space
        hist_low = np.tile(a.low.ravel(), self.history).astype(np.float32)
        hist_high = np.tile(a.high.ravel(), self.history).astype(np.float32)
        obs = env.observation_space
        if isinstance(obs, spaces.Box) and obs.dtype == np.float32 and len(obs.shape) == 1:
            self.observation_space = spaces.Box(np.concatenate([obs.low, hist_low]),
                                                np.concatenate([obs.high, hist_high]), dtype=np.float32)
            self._mode = "concat"
        elif isinstance(obs, spaces.Dict):
            self.observation_space = spaces.Dict({**obs.spaces, "action_history": spaces.Box(hist_low, hist_high)})
            self._mode = "dict"
        else:
            self.observation_space = spaces.Dict({"observation": obs,
                                                  "action_history": spaces.Box(hist_low, hist_high)})
            self._mode = "wrap"

    @staticmethod
    def _check_range(name: str, value: tuple[float, float]) -> tuple[float, float]:
        lo, hi = (float(v) for v in value)
        if not (math.isfinite(lo) and math.isfinite(hi) and 0 <= lo <= hi):
            raise ValueError(f"{name} must be (low, high) with 0 <= low <= high, got {value!r}")
        return lo, hi

    def _to_steps(self, value: float) -> int:
        if self.unit == "steps":
            return int(round(value))
        return int(math.ceil(value / self.period_ms - 1e-9))

    def _draw(self, rng_range: tuple[float, float]) -> int:
        lo, hi = rng_range
        if self.unit == "steps":
            return int(self._rng.integers(int(round(lo)), int(round(hi)) + 1))
        return self._to_steps(float(self._rng.uniform(lo, hi)) if hi > lo else lo)

    def _compose(self, obs: Any) -> Any:
        hist = np.concatenate([a.ravel() for a in self._issued]).astype(np.float32) if self.history else \
            np.zeros(0, np.float32)
        if self._mode == "concat":
            return np.concatenate([obs, hist]).astype(np.float32)
        if self._mode == "dict":
            return {**obs, "action_history": hist}
        return {"observation": obs, "action_history": hist}

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        if seed is not None:
            self._rng = np.random.default_rng(np.random.SeedSequence([seed, 0x5DE1A7]))
        obs, info = self.env.reset(seed=seed, options=options)
        self._t = 0
        self._action_queue: list[tuple[int, int, np.ndarray, int]] = []  # (arrival, issue, action, delay)
        self._obs_queue: list[tuple[int, int, Any, int]] = []
        self._applied = self.neutral_action.copy()
        self._applied_issue = -1
        self._applied_delay = 0
        self._seen = obs
        self._seen_issue = 0
        self._seen_delay = 0
        self._issued: deque[np.ndarray] = deque([self.neutral_action.copy() for _ in range(self.history)],
                                                maxlen=max(self.history, 1))
        return self._compose(obs), info

    def step(self, action):
        space = self.env.action_space
        action = np.asarray(action, dtype=space.dtype)
        # checked when sent, as the env checks it: a bad action sent now would otherwise raise (or be overtaken
        # and vanish) steps later, and the history would show values the env never accepts
        if action.shape != space.shape:
            raise ValueError(f"action must have shape {space.shape}, got {action.shape}")
        if not np.all(np.isfinite(action)):
            raise ValueError(f"action must be finite, got {action!r}")
        if isinstance(space, spaces.Box):
            action = np.clip(action, space.low, space.high)
        t = self._t
        d_a = self._draw(self.action_delay)
        self._action_queue.append((t + d_a, t, action.copy(), d_a))
        arrived = [p for p in self._action_queue if p[0] <= t]
        if arrived:
            newest = max(arrived, key=lambda p: p[1])
            if newest[1] > self._applied_issue:
                self._applied, self._applied_issue, self._applied_delay = newest[2], newest[1], newest[3]
            self._action_queue = [p for p in self._action_queue if p[1] > newest[1]]
        obs, reward, terminated, truncated, info = self.env.step(self._applied)
        if self.history:
            self._issued.append(action.copy())
        self._t = t + 1
        d_o = self._draw(self.obs_delay)
        self._obs_queue.append((self._t + d_o, self._t, obs, d_o))
        ready = [p for p in self._obs_queue if p[0] <= self._t]
        if ready:
            newest = max(ready, key=lambda p: p[1])
            if newest[1] > self._seen_issue:
                self._seen, self._seen_issue, self._seen_delay = newest[2], newest[1], newest[3]
            self._obs_queue = [p for p in self._obs_queue if p[1] > newest[1]]
        info = dict(info)
        info["action_delay_steps"] = self._applied_delay
        info["obs_delay_steps"] = self._seen_delay
        info["applied_action"] = self._applied.copy()
        return self._compose(self._seen), reward, terminated, truncated, info
