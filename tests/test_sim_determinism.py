"""The same command log gives a bit-identical trajectory, run after run (queue clock).

The scripted run and a fresh simulation fed its recorded log must end in the same state, bit for bit
(the scripted arm path itself is checked against a recorded reference in tests/test_approach.py).
"""

from __future__ import annotations

import numpy as np
import pytest


@pytest.mark.slow
def test_recorded_command_log_replays_bit_identically(drake_models_dir):
    from synteleop.sim.config import load_sim_config
    from synteleop.sim.objects import object_preset
    from synteleop.sim.server import build_simulation
    from synteleop.tools.sim_check import run_check

    first = {}
    run_check("sphere", 0.8, record=first)
    assert first["end_time"] > 10.0

    # Replaying the recorded log in a fresh simulation (one advance_to call)
    # reproduces the scripted run exactly.
    config = load_sim_config()
    config.objects = [object_preset("sphere", 0.8).object]
    server = build_simulation(config)
    server.plant.SetPositions(server.plant_context, first["initial_positions"])
    server.simulator.Initialize()
    server.advance_to(first["end_time"], first["messages"])
    assert np.array_equal(server.state(), first["final_state"])
    # And the object really moved (the log is not trivial): it was lifted.
    assert server.object_pose("sphere").translation()[2] > 0.15
