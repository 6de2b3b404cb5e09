"""experiments.delay_sweep --quick: its outputs and its targets (oracle: the analytic boundary)."""

from __future__ import annotations

import csv
import math

from experiments.delay_sweep import main


def test_quick_sweep(tmp_path):
    s = main(["--out", str(tmp_path), "--quick"])
    for name in ("summary.json", "grid.csv", "stability_map.png", "nyquist_ecoflex10.png", "bode_ecoflex30.png",
                 "examples.png"):
        assert (tmp_path / name).exists(), name
    with open(tmp_path / "grid.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) >= 20
    assert s["agreement_fraction"] >= 0.95 and s["agreement_points"] >= 8
    # Target 5 % for both phantoms: the sampled model of the drive (2 kHz), mechanics and phantom columns
    # at the operating point (haptic_env.teleop_slave.rig_sampled_slave) against the simulated bisection
    assert abs(s["critical_delay_rel_error"]["ecoflex10"]) <= 0.05
    assert abs(s["critical_delay_rel_error"]["ecoflex30"]) <= 0.05
    assert s["critical_delay_rel_error_max"] <= 0.05
    assert not math.isfinite(s["critical_delay_analytic_ms"]["ecoflex10"]["kf_1"])  # kf = 1: stable for any delay
    assert s["critical_delay_sim_ms"]["ecoflex10"]["kf_1"] is None
    assert s["wave_max_stable_delay_ms"] >= 1000 and s["tdpa_max_stable_delay_ms"] >= 1000
    assert s["passive_stable_where_pf_unstable"] is True
    # at 1 s, P-F at the passive runs' gain is unstable while wave and TDPA are stable
    long = [r for r in rows if float(r["delay_ms"]) == 1000]
    assert any(r["arch"] == "pf" and not int(r["stable"]) for r in long)
    assert all(int(r["stable"]) for r in long if r["arch"] in ("wave", "tdpa"))
    assert abs(s["pade_rel_error"]["ecoflex10"]["1"]) > abs(s["pade_rel_error"]["ecoflex10"]["5"])
    assert s["realtime_factor"] > 0
