"""The emulated ODrive axis (plant_emulator/nodes/odrive.py) against ODrive's published CAN
Simple behaviour: the state machine, the axis watchdog, Clear_Errors, the torque limit."""

from __future__ import annotations

import math

import pytest

from exo_rt.can.dbcload import load_dbc
from exo_rt.resources import dbc_dir
from plant_emulator.nodes.odrive import OdriveAxis, OdriveCodes, OdriveError

IDLE, CLOSED = 1, 8
WATCHDOG = 0x800


def _codes() -> OdriveCodes:
    hb = load_dbc(dbc_dir() / "odrive_cansimple.dbc").get_message_by_name("Axis1_Heartbeat")
    return OdriveCodes.from_tables(hb.get_signal_by_name("Axis_State").choices,
                                   hb.get_signal_by_name("Axis_Error").choices)


def _axis(wd: int = 5, limit: float = 60.0) -> OdriveAxis:
    return OdriveAxis("drive_knee_l", limit, wd, _codes())


def test_closed_loop_applies_the_torque_and_idle_drops_it() -> None:
    a = _axis()
    assert (a.status, a.fault, a.enabled) == (IDLE, 0, False)
    assert a.set_input_torque(12.5, 0) and a.tick(1) == 0.0  # IDLE: the input waits
    assert a.request_state(CLOSED, 1) and a.enabled and a.tick(2) == 12.5
    assert a.request_state(IDLE, 2) and a.tick(3) == 0.0 and a.status == IDLE
    assert a.request_state(3, 3) and a.status == IDLE  # a calibration completes at once
    assert a.status_name() == "IDLE" and a.fault_name() == "NONE"


def test_the_watchdog_counts_from_power_on_and_every_frame_feeds_it() -> None:
    a = _axis(wd=5)
    for step in range(4):
        a.tick(step)
    assert a.fault == 0
    a.tick(5)
    assert a.fault == WATCHDOG and a.status == IDLE and a.fault_name() == "WATCHDOG_TIMER_EXPIRED"
    assert a.request_state(CLOSED, 6) and a.status == IDLE and a.refused == 1  # refused with an error
    a.clear_errors(6)
    assert a.fault == 0 and a.status == IDLE  # cleared, still idle
    assert a.request_state(CLOSED, 6) and a.set_input_torque(-3.0, 6)
    for step in range(7, 11):  # fed at 6, 7, ...: torque frames keep it alive
        assert a.tick(step) == -3.0
        a.set_input_torque(-3.0, step)
    a.feed(11)  # any frame of the node, e.g. an unused command
    assert a.tick(15) == -3.0 and a.tick(16) == 0.0 and a.fault == WATCHDOG  # 5 steps after 11


def test_torque_clamped_to_the_drive_limit_and_bad_values_refused() -> None:
    a = _axis(limit=60.0)
    a.request_state(CLOSED, 0)
    assert a.set_input_torque(75.0, 0) and a.tick(0) == 60.0 and a.clamped == 1
    assert a.set_input_torque(-61.0, 0) and a.tick(0) == -60.0 and a.clamped == 2
    assert not a.set_input_torque(math.nan, 0) and a.rejected == 1 and a.tick(0) == -60.0
    assert not a.request_state(5.5, 0) and a.fault == 0x1  # INVALID_STATE, not an axis state
    assert a.status == IDLE and a.tick(0) == 0.0


def test_injected_faults_by_axis_error_name() -> None:
    a = _axis()
    codes = a.codes
    assert codes.fault_code("MOTOR_FAILED", "t") == 64 and codes.fault_code("encoder_failed", "t") == 256
    assert codes.fault_code("internal", "t") == 512  # the project's generic name: CONTROLLER_FAILED
    a.request_state(CLOSED, 0)
    a.set_input_torque(1.0, 0)
    a.latch_fault(codes.fault_code("motor_failed", "t"))
    assert a.faulted and a.tick(0) == 0.0 and a.fault_name() == "MOTOR_FAILED"
    with pytest.raises(OdriveError, match="unknown fault 'overforce'"):
        codes.fault_code("overforce", "fault drive_knee_l")
    with pytest.raises(OdriveError, match="limit must be > 0"):
        OdriveAxis("x", 0.0, 5, codes)
