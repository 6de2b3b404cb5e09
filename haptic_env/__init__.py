"""The 2-DoF tool-tissue probing rig as gymnasium environments, with sim, CAN and replay backends."""

import os

# headless rendering by default; a user's own choice (e.g. glfw with a screen) wins
os.environ.setdefault("MUJOCO_GL", "egl")
# Mesa's software rasteriser (llvmpipe) draws the small camera frames in the calling thread: its default
# worker threads (one per core) cost more to wake than a 128 px frame takes, and in vector envs every
# worker process would start its own; the frames are pixel-identical. Read when the first renderer starts.
os.environ.setdefault("LP_NUM_THREADS", "0")

from haptic_env.backend import AxisSetpoints, Backend, DriveMode, GroundTruth, Sample  # noqa: E402
from haptic_env.envs import register_envs  # noqa: E402
from haptic_env.params import (  # noqa: E402
    ECOFLEX10,
    ECOFLEX30,
    PHANTOM_PRESETS,
    InclusionParams,
    PhantomParams,
    RigParams,
    phantom_preset,
)

register_envs()

__all__ = [
    "AxisSetpoints", "Backend", "DriveMode", "GroundTruth", "Sample", "ECOFLEX10", "ECOFLEX30", "PHANTOM_PRESETS",
    "InclusionParams", "PhantomParams", "RigParams", "phantom_preset",
]
