"""Rig parameters: derived values against closed form, and validation errors that name the field."""

import dataclasses
import math

import pytest

from haptic_env.params import (
    ECOFLEX10,
    ECOFLEX30,
    PSI_TO_PA,
    AxisKinematics,
    CameraParams,
    InclusionParams,
    MotorParams,
    PhantomParams,
    RigParams,
    phantom_preset,
)


def test_kinematics_from_the_paper():
    ax = AxisKinematics()
    # 35 mm = 20,000 increments; 4096 increments per motor turn; 1:10 gear
    assert ax.m_per_increment == pytest.approx(1.75e-6)
    pinion_turns = 20_000 / 4096 / 10
    assert ax.pinion_radius_m == pytest.approx(0.035 / (2 * math.pi * pinion_turns))
    assert ax.pinion_radius_m == pytest.approx(11.41e-3, abs=0.01e-3)
    # 200 rpm at the motor is 23.9 mm/s at the carriage (hardware notes)
    assert 200 * 2 * math.pi / 60 * ax.m_per_motor_rad == pytest.approx(23.9e-3, abs=0.05e-3)
    # the phantom's axis has the same motor, gear and rack and pinion: the same 1.75 um per increment
    tissue = RigParams().tissue_axis
    assert tissue.m_per_increment == pytest.approx(1.75e-6)
    assert tissue.pinion_radius_m == pytest.approx(ax.pinion_radius_m)
    assert tissue.travel_m == 0.014 and tissue.lower_limit_m == -0.007


def test_phantom_moduli_from_the_datasheet():
    # neo-Hookean: engineering stress at stretch 2 is E/3 (2 - 1/4)
    for preset, psi in ((ECOFLEX10, 8), (ECOFLEX30, 10)):
        assert preset.youngs_modulus_Pa / 3 * (2 - 0.25) == pytest.approx(psi * PSI_TO_PA)
    assert phantom_preset("ecoflex30") is ECOFLEX30
    with pytest.raises(ValueError, match="ecoflex99"):
        phantom_preset("ecoflex99")


@pytest.mark.parametrize(
    "factory, field",
    [
        (lambda: dataclasses.replace(ECOFLEX10, youngs_modulus_Pa=-1.0), "youngs_modulus_Pa"),
        (lambda: AxisKinematics(gear_ratio=0.0), "gear_ratio"),
        (lambda: MotorParams(torque_constant_Nm_A=float("nan")), "torque_constant_Nm_A"),
        (lambda: CameraParams(roi_size_m=1.0), "roi_size_m"),
        (lambda: RigParams(camera=CameraParams(roi_center_m=(0.2, 0.0))), "roi_center_m"),
        (lambda: InclusionParams(youngs_modulus_Pa=-5.0), "youngs_modulus_Pa"),
        (lambda: ECOFLEX10.with_inclusion(InclusionParams(center_m=0.02)), "center_m"),
        (lambda: RigParams(physics_timestep_s=0.0003), "physics_timestep_s"),
        (lambda: PhantomParams(name="x", youngs_modulus_Pa=1e5, density_kg_m3=1000, column_radius_m=0.001),
         "column_radius_m"),
    ],
)
def test_invalid_parameters_name_the_field(factory, field):
    with pytest.raises(ValueError, match=field):
        factory()
