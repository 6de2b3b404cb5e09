"""Stability of delayed teleoperation: linear models, margins, two-port absolute stability, Colgate's
sampled-wall bound, and plots (``controllers.stability.plots``, imported on demand because it loads
matplotlib). Results are python-control objects plus small dataclasses."""

from controllers.stability.colgate import ColgateBound, colgate_bound, sampled_wall_loop, sampled_wall_stable
from controllers.stability.margins import (
    DelayMargin,
    GainMargin,
    NyquistResult,
    SampledMargins,
    critical_gain,
    critical_gain_curve,
    critical_gain_pade,
    delay_margin,
    delay_margin_nyquist,
    delay_margin_pade,
    nyquist_stability,
    sampled_critical_gains,
    sampled_margins,
)
from controllers.stability.models import (
    LinearEnvironment,
    SampledSlave,
    SlaveTracking,
    TeleopLinearModel,
    linear_model,
    linearise_stiffness,
    multi_axis_critical_delay,
    principal_stiffnesses,
)
from controllers.stability.twoport import HybridParameters, LlewellynResult, hybrid_parameters, llewellyn

__all__ = [
    "ColgateBound",
    "HybridParameters",
    "LlewellynResult",
    "colgate_bound",
    "hybrid_parameters",
    "llewellyn",
    "sampled_wall_loop",
    "sampled_wall_stable",
    "DelayMargin",
    "GainMargin",
    "LinearEnvironment",
    "NyquistResult",
    "SampledMargins",
    "SampledSlave",
    "SlaveTracking",
    "TeleopLinearModel",
    "critical_gain",
    "critical_gain_curve",
    "critical_gain_pade",
    "delay_margin",
    "delay_margin_nyquist",
    "delay_margin_pade",
    "linear_model",
    "linearise_stiffness",
    "multi_axis_critical_delay",
    "nyquist_stability",
    "principal_stiffnesses",
    "sampled_critical_gains",
    "sampled_margins",
]
