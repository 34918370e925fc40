"""ODrive CANSimple codec against the exact bytes of CAN.md §2.7 (node 3)."""

import math

import pytest
from hypothesis import given, settings, strategies as st

from common.motors.protocols.odrive import codec as od
from common.motors.protocols.odrive.codec import AxisState, Cmd, Heartbeat

pytestmark = pytest.mark.pure


def h(s: str) -> bytes:
    return bytes.fromhex(s.replace(" ", ""))


def test_worked_examples_node_3():
    f = od.set_controller_mode(3, od.ControlMode.TORQUE_CONTROL, od.InputMode.PASSTHROUGH)
    assert (f.arbitration_id, f.data) == (0x06B, h("01 00 00 00 01 00 00 00"))
    f = od.set_axis_state(3, AxisState.CLOSED_LOOP_CONTROL)
    assert (f.arbitration_id, f.data) == (0x067, h("08 00 00 00 00 00 00 00"))
    f = od.set_input_torque(3, 0.5)
    assert (f.arbitration_id, f.data) == (0x06E, h("00 00 00 3F 00 00 00 00"))
    f = od.set_input_pos(3, 1.25, 0.5, -0.2)
    assert (f.arbitration_id, f.data) == (0x06C, h("00 00 A0 3F F4 01 38 FF"))
    f = od.request(3, Cmd.GET_ENCODER_ESTIMATES)
    assert (f.arbitration_id, f.is_remote_frame, f.dlc, f.data) == (0x069, True, 8, b"")
    assert od.decode_encoder_estimates(h("00 00 20 40 00 00 80 BF")) == (2.5, -1.0)
    assert od.encode_encoder_estimates(3, 2.5, -1.0).data == h("00 00 20 40 00 00 80 BF")
    hb = od.decode_heartbeat(h("00 00 00 00 08 00 00 00"))
    assert hb.axis_error == 0 and hb.axis_state == AxisState.CLOSED_LOOP_CONTROL
    assert od.estop(3) == (0x062, b"", False, False, None)
    assert od.clear_errors(3).arbitration_id == 0x078 and od.clear_errors(3).data == h("00")
    assert od.clear_errors(3, "0.5").data == b""
    assert od.request(3, Cmd.GET_ERROR).arbitration_id == 0x063


def test_heartbeat_versions_differ():
    raw = h("00 00 00 00 01 00 01 00")            # 0.6 idle, trajectory done
    hb6 = od.decode_heartbeat(raw, "0.6")
    assert hb6.trajectory_done and not hb6.encoder_error_flag
    hb5 = od.decode_heartbeat(raw, "0.5")          # the 0.5 layout reads bit 48 as an encoder flag
    assert hb5.encoder_error_flag and not hb5.trajectory_done
    for v in od.VERSIONS:
        hb = Heartbeat(od.WATCHDOG_06, 1, 0, True)
        assert od.decode_heartbeat(od.encode_heartbeat(3, hb, v).data, v)[:2] == (od.WATCHDOG_06, 1)


def test_ids_and_errors():
    assert od.arb_id(1, Cmd.SET_INPUT_POS) == 0x2C
    assert od.split_id(0x06E) == (3, Cmd.SET_INPUT_TORQUE)
    assert od.error_names(od.WATCHDOG_06 | od.ESTOP_06) == "WATCHDOG_TIMER_EXPIRED|ESTOP_REQUESTED"
    assert od.error_names(0) == "none"
    assert od.error_names(od.WATCHDOG_05, "0.5") == "WATCHDOG_TIMER_EXPIRED"
    assert od.feeds_watchdog(Cmd.SET_INPUT_TORQUE, "0.6") and not od.feeds_watchdog(Cmd.HEARTBEAT, "0.6")
    assert od.feeds_watchdog(Cmd.HEARTBEAT, "0.5")
    with pytest.raises(ValueError, match="8 data bytes"):
        od.decode_encoder_estimates(bytes(4))


@settings(max_examples=300, deadline=None)
@given(st.floats(-1e4, 1e4, allow_nan=False), st.floats(-1e3, 1e3, allow_nan=False))
def test_float_round_trip(pos, vel):
    p, v = od.decode_encoder_estimates(od.encode_encoder_estimates(5, pos, vel).data)
    assert math.isclose(p, pos, rel_tol=2 ** -23, abs_tol=1e-38)
    assert math.isclose(v, vel, rel_tol=2 ** -23, abs_tol=1e-38)
    t = od.decode_f32(od.set_input_torque(5, vel).data)
    assert math.isclose(t, vel, rel_tol=2 ** -23, abs_tol=1e-38)
