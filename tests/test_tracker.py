"""The synthetic tracker's start trigger (--start-on): the first start message fixes the script's frame 0."""

import pytest

from synteleop.processes.tracker import StartTrigger

PERIOD = 1.0 / 30.0  # [s] a frame


def test_a_start_at_frame_0_is_kept():
    trigger = StartTrigger()
    trigger.fire(0)
    trigger.fire(3)  # the start channel keeps publishing
    assert trigger.index == 0
    assert trigger.script_time(5, PERIOD) == pytest.approx(5 * PERIOD)


def test_the_script_waits_for_the_first_start():
    trigger = StartTrigger()
    assert trigger.script_time(7, PERIOD) == 0.0
    trigger.fire(7)
    trigger.fire(8)
    assert trigger.script_time(7, PERIOD) == 0.0
    assert trigger.script_time(10, PERIOD) == pytest.approx(3 * PERIOD)


def test_without_start_on_the_script_starts_at_frame_0():
    assert StartTrigger(0).script_time(4, PERIOD) == pytest.approx(4 * PERIOD)
