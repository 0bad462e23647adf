"""Scripted grasp-and-lift (sim-check) per object and controller."""

from __future__ import annotations

import pytest

PD_CASES = [("sphere", 0.2), ("sphere", 0.8), ("cube", 0.2), ("cube", 0.8), ("mustard", -1.0)]


@pytest.mark.slow
@pytest.mark.parametrize("object_name,mu", PD_CASES)
def test_default_controller_grasps_and_lifts(drake_models_dir, object_name, mu):
    from synteleop.tools.sim_check import run_check

    result = run_check(object_name, mu, "pd")
    assert result["grasped"], result
    assert result["lifted"], result
    assert result["lift_height_m"] > 0.1
    assert result["palm_distance_end_m"] < 0.1
    assert result["commands"]["allegro"]["rejected"] == 0


@pytest.mark.slow
def test_published_inverse_dynamics_controller_fails_to_lift(drake_models_dir):
    """kp=20, kd=5, ki=1 are accelerations: M(q) of a finger is ~1e-4 kg m^2, so the grip is weak."""
    from synteleop.tools.sim_check import run_check

    result = run_check("sphere", 0.8, "inverse_dynamics")
    assert not result["lifted"], result
    # The fingers neither reach their targets nor squeeze: torque far below 0.7 N m.
    assert result["finger_tracking_error_rad"] > 0.3, result
    assert result["finger_torque_at_rise_Nm"] < 0.05, result
