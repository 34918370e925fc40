"""MIT codec: the exact bytes of CAN.md §1.9, and round trips over each profile's whole range."""

import pytest
from hypothesis import given, settings, strategies as st

from common.motors.protocols.mit import codec as mit
from common.motors.protocols.mit.codec import MitCommand, PROFILES

pytestmark = pytest.mark.pure

AK80 = PROFILES["ak80-6"]
DM = PROFILES["dm-j4310"]
REQUIRED = ("dm-j4310", "ak80-6", "ak60-6", "ak10-9")


def h(s: str) -> bytes:
    return bytes.fromhex(s.replace(" ", ""))


def test_ak80_6_worked_command():
    f = mit.command_frame(AK80, 1, MitCommand(p=1.0, v=0.5, kp=20, kd=1.0, t=0.8))
    assert f.arbitration_id == 0x001
    assert f.data == h("8A 3C 80 C0 A3 33 38 88")


def test_ak80_6_pure_torque_and_limp():
    assert mit.torque_frame(AK80, 1, 1.5).data == h("7F FF 7F F0 00 00 08 FF")
    assert mit.torque_frame(AK80, 1, 0.0).data == h("7F FF 7F F0 00 00 07 FF")


def test_ak80_6_worked_reply():
    fb = mit.unpack_reply(AK80, h("01 8A 3C 80 C8 88 23 00"))
    assert fb.motor_id == 1 and fb.status is None
    assert fb.p == pytest.approx(0.99966, abs=1e-5)
    assert fb.v == pytest.approx(0.46398, abs=1e-5)
    assert fb.t == pytest.approx(0.8000, abs=1e-4)
    assert fb.temperature_c == 35 and fb.error == 0
    # and the simulated drive produces exactly these bytes
    assert mit.pack_reply(AK80, 1, 1.0, 0.5, 0.8, temperature_c=35) == h("01 8A 3C 80 C8 88 23 00")


def test_dm_j4310_worked_examples():
    assert mit.command_frame(DM, 1, MitCommand(t=1.0, kd=0.5)).data == h("7F FF 7F F0 00 19 98 CC")
    assert mit.command_frame(DM, 1, MitCommand(p=0.5, kp=10, kd=0.3)).data == h("85 1E 7F F0 51 0F 57 FF")
    fb = mit.unpack_reply(DM, h("11 85 1E 7B B8 32 20 1E"))
    assert (fb.status, fb.motor_id) == (1, 1)
    assert fb.p == pytest.approx(0.49992, abs=1e-5)
    assert fb.v == pytest.approx(-1.0037, abs=1e-4)
    assert fb.t == pytest.approx(0.2466, abs=1e-4)
    assert (fb.temperature_c, fb.temperature2_c) == (32, 30)
    assert DM.reply_id(1) == 0x011


def test_special_frames_and_damiao_service():
    assert mit.ENABLE == h("FF FF FF FF FF FF FF FC")
    assert mit.DISABLE == h("FF FF FF FF FF FF FF FD")
    assert mit.ZERO_POSITION == h("FF FF FF FF FF FF FF FE")
    assert mit.CLEAR_ERROR == h("FF FF FF FF FF FF FF FB")
    assert mit.special_kind(mit.DISABLE) == "disable"
    assert mit.special_kind(h("7F FF 7F F0 00 00 07 FF")) is None
    assert mit.dm_refresh(1) == (0x7FF, h("01 00 CC 00 00 00 00 00"), False, False, None)
    assert mit.dm_read_register(1, mit.DM_RID_PMAX).data == h("01 00 33 15 00 00 00 00")
    assert mit.dm_write_register(1, mit.DM_RID_CTRL_MODE, 1).data == h("01 00 55 0A 01 00 00 00")
    assert mit.dm_write_register(1, mit.DM_RID_TIMEOUT, 400).data == h("01 00 55 09 90 01 00 00")
    assert mit.dm_decode_register_value(mit.DM_RID_PMAX, h("00 00 48 41")) == 12.5


def test_command_at_all_maxima_never_reads_as_a_special_frame():
    lim = AK80.limits
    d = mit.pack_command(lim, MitCommand(lim.p_max, lim.v_max, lim.kp_max, lim.kd_max, lim.t_max))
    assert mit.special_kind(d) is None and d[:5] == b"\xff" * 5


def test_out_of_range_is_clamped_not_wrapped():
    assert mit.torque_frame(AK80, 1, 1e6).data == mit.torque_frame(AK80, 1, 12.0).data
    assert mit.torque_frame(AK80, 1, -1e6).data == mit.torque_frame(AK80, 1, -12.0).data


def test_reply_lengths():
    six = mit.pack_reply(PROFILES["katz"], 3, 0.1, 0.2, 0.3)
    assert len(six) == 6
    fb = mit.unpack_reply(PROFILES["katz"], six)
    assert fb.motor_id == 3 and fb.temperature_c is None
    with pytest.raises(ValueError, match="6 or 8"):
        mit.unpack_reply(AK80, bytes(7))


def test_reply_matching_rules():
    # Damiao: on arbitration id; CubeMars: on data[0]; own command (echo) never matches
    d = mit.pack_reply(DM, 1, 0, 0, 0)
    assert mit.reply_matches(DM, 1, 0x11, 0x11, d)
    assert not mit.reply_matches(DM, 1, 0x11, 0x12, d)
    a = mit.pack_reply(AK80, 2, 0, 0, 0)
    assert mit.reply_matches(AK80, 2, 0x000, 0x000, a)
    assert not mit.reply_matches(AK80, 1, 0x000, 0x000, a)
    cmd = mit.torque_frame(AK80, 2, 0.0)
    assert not mit.reply_matches(AK80, 2, 0x002, cmd.arbitration_id, cmd.data)


def test_profile_override():
    p = PROFILES["ak60-6"].with_limits(v_max=50.0, t_max=0.0)
    assert p.limits.v_max == 50.0 and p.limits.t_max == 15.0


def _check(x, decoded, lo, hi, bits):
    step = mit.lsb(lo, hi, bits)
    x = min(max(x, lo), hi)
    assert decoded <= x + 1e-9 * step + 1e-12
    assert x - decoded < step * (1 + 1e-9)


@pytest.mark.parametrize("name", REQUIRED)
@settings(max_examples=300, deadline=None)
@given(data=st.data())
def test_command_round_trip_within_one_lsb(name, data):
    lim = PROFILES[name].limits
    fl = lambda lo, hi: st.floats(lo, hi, allow_nan=False)
    cmd = MitCommand(data.draw(fl(-lim.p_max, lim.p_max)), data.draw(fl(-lim.v_max, lim.v_max)),
                     data.draw(fl(0, lim.kp_max)), data.draw(fl(0, lim.kd_max)),
                     data.draw(fl(-lim.t_max, lim.t_max)))
    back = mit.unpack_command(lim, mit.pack_command(lim, cmd))
    _check(cmd.p, back.p, -lim.p_max, lim.p_max, 16)
    _check(cmd.v, back.v, -lim.v_max, lim.v_max, 12)
    _check(cmd.kp, back.kp, 0, lim.kp_max, 12)
    raw = mit.pack_command(lim, cmd)
    assert mit.special_kind(raw) is None
    if raw[:5] != b"\xff" * 5:                   # else kd was lowered one LSB on purpose
        _check(cmd.kd, back.kd, 0, lim.kd_max, 12)
    _check(cmd.t, back.t, -lim.t_max, lim.t_max, 12)


@pytest.mark.parametrize("name", REQUIRED)
@settings(max_examples=300, deadline=None)
@given(data=st.data())
def test_reply_round_trip_within_one_lsb(name, data):
    prof = PROFILES[name]
    lim = prof.limits
    fl = lambda lo, hi: st.floats(lo, hi, allow_nan=False)
    p, v, t = data.draw(fl(-lim.p_max, lim.p_max)), data.draw(fl(-lim.v_max, lim.v_max)), data.draw(fl(-lim.t_max, lim.t_max))
    mid = data.draw(st.integers(0, 15))
    fb = mit.unpack_reply(prof, mit.pack_reply(prof, mid, p, v, t, temperature_c=40, error=0))
    assert fb.motor_id == mid
    _check(p, fb.p, -lim.p_max, lim.p_max, 16)
    _check(v, fb.v, -lim.v_max, lim.v_max, 12)
    _check(t, fb.t, -lim.t_max, lim.t_max, 12)


def _decoded_torque(lim, t_send):
    return mit.unpack_command(lim, mit.pack_command(lim, MitCommand(t=t_send))).t


@settings(max_examples=60, deadline=None)
@given(name=st.sampled_from(sorted(PROFILES)), frac=st.floats(-0.98, 0.98))
def test_torque_rounding_bounds_each_frame_and_dither_removes_the_mean_bias(name, frac):
    lim = PROFILES[name].limits
    one = mit.lsb(-lim.t_max, lim.t_max, mit.T_BITS)
    t = frac * lim.t_max
    trunc = _decoded_torque(lim, mit.torque_to_send(lim, t, "truncate")[0])
    assert -one - 1e-9 <= trunc - t <= 1e-9                   # the drive truncates: at most 1 low
    near = _decoded_torque(lim, mit.torque_to_send(lim, t, "nearest")[0])
    assert abs(near - t) <= 0.5 * one + 1e-9
    r, got = 0.0, []
    for _ in range(400):
        send, r = mit.torque_to_send(lim, t, "dither", r)
        got.append(_decoded_torque(lim, send))
        assert abs(got[-1] - t) <= one + 1e-9                  # never more than an LSB off
    assert abs(sum(got) / len(got) - t) < 0.02 * one           # and no bias on average


def test_zero_torque_decodes_below_zero_unless_dithered():
    lim = DM.limits
    one = mit.lsb(-lim.t_max, lim.t_max, mit.T_BITS)
    assert _decoded_torque(lim, 0.0) == pytest.approx(-0.5 * one)     # CAN.md §1.2
    r, total = 0.0, 0.0
    for _ in range(100):
        send, r = mit.torque_to_send(lim, 0.0, "dither", r)
        total += _decoded_torque(lim, send)
    assert abs(total / 100) < 0.02 * one


@settings(max_examples=60, deadline=None)
@given(name=st.sampled_from(sorted(PROFILES)), frac=st.floats(-1.2, 1.2),
       rounding=st.sampled_from(["truncate", "nearest", "dither"]))
def test_a_joints_one_call_gives_the_frame_and_residual_of_the_two_steps(name, frac, rounding):
    """The same crate functions composed in the crate or here: equal bit for bit."""
    prof = PROFILES[name]
    lim = prof.limits
    r1 = r2 = 0.0
    for k in range(5):                      # the residual carried from frame to frame
        t = frac * lim.t_max * (1 - 0.1 * k)
        f, r1 = mit.torque_command(prof, 3, t, rounding, r1)
        send, r2 = mit.torque_to_send(lim, t, rounding, r2)
        assert f == mit.torque_frame(prof, 3, send) and r1 == r2


def test_a_profile_survives_pickling_with_its_codec():
    import pickle
    for prof in (DM, AK80.with_limits(t_max=20.0)):
        back = pickle.loads(pickle.dumps(prof))
        assert back == prof
        cmd = MitCommand(0.5, 1.0, 10.0, 0.3, -1.5)
        assert mit.pack_command(back.limits, cmd) == mit.pack_command(prof.limits, cmd)
    with pytest.raises(ValueError, match="rounding"):
        mit.torque_command(DM, 1, 1.0, "round")
