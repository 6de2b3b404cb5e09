"""The true deformation of the phantom, defined physically from the top view.

deformation % = 100 x (top-view area the phantom has lost) / (area it loses at full knife travel with
the phantom centred on the knife), clipped to [0, 100]. The lost area is the area swept by the front
face: sum over columns of (displacement x pitch). It is what the top camera sees shrink, so the
vision models' continuous target and the contour baseline measure the same thing.
The reference loss is found once per phantom by pushing the knife kinematically to full travel in a
scratch copy of the simulation and letting the columns settle.
"""

from __future__ import annotations

import functools

import mujoco
import numpy as np

from haptic_env.params import RigParams


def area_loss_m2(column_displacements_m: np.ndarray, pitch_m: float) -> float:
    """Top-view area lost by the phantom (m^2) for the given column displacements (m)."""
    # np.add.reduce is what np.sum runs, without its Python-level dispatch (the backend calls this per step)
    return float(np.add.reduce(np.asarray(column_displacements_m, dtype=float)) * pitch_m)


@functools.lru_cache(maxsize=32)
def reference_area_loss_m2(rig: RigParams) -> float:
    """Area lost at full tool travel with the tissue axis at home (m^2), from a quasi-static push."""
    from haptic_env.sim.model import RigModel  # local imports: the model's users import this module
    from haptic_env.sim.posing import pose_axes

    rm = RigModel.build(rig)
    d = mujoco.MjData(rm.model)
    pose_axes(rm, d, rig.tool_axis.travel_m, 0.0, speed_m_s=0.05, settle_s=0.3)
    return area_loss_m2(rm.column_displacements(d), rig.phantom.column_pitch_m)


def deformation_from_loss_pct(loss_m2: float, reference_loss_m2: float) -> float:
    """Deformation (0-100 %) from a lost area and the reference loss at full travel (m^2)."""
    return min(100.0, max(0.0, 100.0 * loss_m2 / reference_loss_m2))


def deformation_pct(column_displacements_m: np.ndarray, rig: RigParams) -> float:
    """Deformation (0-100 %) as defined in this module's docstring."""
    loss = area_loss_m2(column_displacements_m, rig.phantom.column_pitch_m)
    return deformation_from_loss_pct(loss, reference_area_loss_m2(rig))
