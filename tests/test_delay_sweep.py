"""experiments.delay_sweep --quick: its outputs and its targets (oracle: the analytic boundary)."""

from __future__ import annotations

import csv
import math

import numpy as np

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


def test_bisection_reports_only_delays_it_ran(monkeypatch):
    """Against an exact threshold (stable below T*): the bracket's ends are delays that were run and seen stable /
    unstable; when the search runs out of steps, or the loop is unstable without delay, there is no critical delay."""
    from experiments import delay_sweep

    for t_star, predicted, want in ((42.5, 40, (42, 43)), (2.5, 100, (2, 3)), (0.0, 40, None), (2000.5, 40, None)):
        ran: dict[int, bool] = {}

        def fake(task, t_star=t_star, ran=ran):
            ran[task["delay_ms"]] = task["delay_ms"] < t_star
            return {"stable": ran[task["delay_ms"]]}

        monkeypatch.setattr(delay_sweep, "simulate_point", fake)
        r = delay_sweep.bisect_critical_delay(("ecoflex10", 2.0, predicted, "truth", 0))
        if want is None:
            assert r["critical_ms"] is None and not r["bracketed"]
        else:
            assert (r["stable_ms"], r["unstable_ms"]) == want and r["critical_ms"] == sum(want) / 2
        for key, stable in (("stable_ms", True), ("unstable_ms", False)):
            if r[key] is not None:
                assert ran[r[key]] is stable  # every reported end was run, with that outcome


def test_passive_figures_say_nothing_without_passive_runs():
    """No wave / TDPA run where P-F is unstable: the claim is untested (None); a passive architecture unstable at its
    first delay has no max stable delay (None, not -1)."""
    from experiments.delay_sweep import passive_figures

    pf = [{"arch": "pf", "tissue": "t", "delay_ms": d, "stable": d < 100} for d in (50, 100, 200)]
    assert passive_figures(pf) == {"wave_max_stable_delay_ms": None, "tdpa_max_stable_delay_ms": None,
                                   "passive_stable_where_pf_unstable": None}
    runs = pf + [{"arch": "wave", "tissue": "t", "delay_ms": d, "stable": True} for d in (100, 200)] + \
        [{"arch": "tdpa", "tissue": "t", "delay_ms": d, "stable": False} for d in (100, 200)]
    assert passive_figures(runs) == {"wave_max_stable_delay_ms": 200.0, "tdpa_max_stable_delay_ms": None,
                                     "passive_stable_where_pf_unstable": False}


def test_a_fused_force_run_depends_on_its_task_only():
    """The same task gives the same run whether a worker's slave is fresh or has run other tasks before (the noise
    seed comes from the task, not from the worker's history)."""
    from experiments import delay_sweep

    task = {"tissue": "ecoflex30", "arch": "pf", "gain": 2.0, "delay_ms": 20, "duration_s": 2.0, "source": "fused",
            "seed": 0, "keep": True}
    first = delay_sweep.simulate_point(task)["series"]
    delay_sweep.simulate_point({**task, "delay_ms": 40, "keep": False})
    again = delay_sweep.simulate_point(task)["series"]
    np.testing.assert_array_equal(first, again)
