"""The robot link's wire protocol: encodings, each rejection rule counted, the replay
window, staleness without a shared clock, the watchdog and the limits (robot side),
COBS framing, keys, and 10,000 hostile packets that move nothing."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tubeherd.errors import InputError
from tubeherd.plants.hardware.fuzz import fuzz_packets
from tubeherd.plants.hardware.protocol import (
    COMMAND_SIZE,
    NACK_SIZE,
    STATUS_SIZE,
    WINDOW,
    Flag,
    Reject,
    RobotEndpoint,
    RobotLimits,
    Status,
    WireCommand,
    cobs_decode,
    cobs_encode,
    decode_command,
    decode_nack,
    decode_status,
    encode_command,
    encode_status,
    load_key,
)

KEY = bytes(range(32))
SESSION = 0x1234ABCD
f32 = st.floats(width=32, allow_nan=False, allow_infinity=False)


def cmd(seq, t_us, v=0.1, w=0.0, robot=1, session=SESSION, lifetime=0.3, flags=0, key=KEY):
    return encode_command(key, WireCommand(robot, seq, session, t_us, v, w, lifetime, flags))


def robot(**kw):
    return RobotEndpoint(1, KEY, SESSION, RobotLimits(**kw))


@given(
    robot=st.integers(0, 255),
    seq=st.integers(0, 2**64 - 1),
    session=st.integers(0, 2**32 - 1),
    t=st.integers(0, 2**64 - 1),
    v=f32,
    w=f32,
    life=st.integers(0, 65535),
    flags=st.integers(0, 255),
)
@settings(max_examples=300, deadline=None)
def test_command_round_trip(robot, seq, session, t, v, w, life, flags):
    c = WireCommand(robot, seq, session, t, v, w, life / 1000, flags)
    p = encode_command(KEY, c)
    assert len(p) == COMMAND_SIZE == 68
    assert decode_command(p) == c


@given(
    ack=st.integers(0, 2**64 - 1),
    v=f32,
    counts=st.lists(st.integers(0, 2**32 - 1), min_size=8, max_size=8),
)
@settings(max_examples=200, deadline=None)
def test_status_round_trip_and_signature(ack, v, counts):
    from tubeherd.plants.hardware.protocol import COUNTER_NAMES

    s = Status(
        2,
        ack,
        SESSION,
        123,
        3.9,
        (v, 0.5, -1.0),
        v,
        0.25,
        6,
        dict(zip(COUNTER_NAMES, counts, strict=True)),
    )
    p = encode_status(KEY, s)
    assert len(p) == STATUS_SIZE == 116
    got = decode_status(KEY, p)
    assert got is not None and got.ack_seq == ack and got.counters == s.counters
    assert got.odometry[1] == 0.5 and got.v == v
    assert decode_status(bytes(32), p) is None  # another key
    assert decode_status(KEY, p[:-1] + bytes([p[-1] ^ 1])) is None


@given(st.binary(max_size=700))
@settings(max_examples=400, deadline=None)
def test_cobs_round_trip_has_no_zero_inside(data):
    frame = cobs_encode(data)
    assert frame[-1] == 0 and 0 not in frame[:-1]
    assert len(frame) <= len(data) + len(data) // 254 + 2
    assert cobs_decode(frame[:-1]) == data


def test_cobs_rejects_broken_frames():
    assert cobs_decode(b"") is None
    assert cobs_decode(b"\x05ab") is None  # the code runs past the end
    assert cobs_decode(b"\x03a\x00") is None  # a zero inside


def test_accepts_a_valid_command_and_answers_with_a_status():
    r = robot()
    verdict, reply = r.receive(cmd(10, 1_000, v=0.1, w=0.2), 5_000)
    assert verdict is Reject.ACCEPTED and r.target == pytest.approx((0.1, 0.2))
    s = decode_status(KEY, reply)
    assert s.ack_seq == 10 and s.session == SESSION and s.counters["accepted"] == 1


def test_each_rejection_rule_is_counted_once():
    r = robot()
    t = 1_000_000
    assert r.receive(cmd(100, t), t)[0] is Reject.ACCEPTED
    cases = [
        (b"\x00" * 10, Reject.MALFORMED),
        (cmd(101, t)[:-1], Reject.MALFORMED),
        (cmd(101, t, robot=2), Reject.FOREIGN),
        (cmd(101, t, key=bytes(32)), Reject.UNAUTHENTICATED),
        (cmd(101, t, v=math.nan), Reject.MALFORMED),
        (cmd(101, t, lifetime=0.0), Reject.MALFORMED),
        (cmd(101, t, lifetime=1.5), Reject.MALFORMED),
        (cmd(101, t, flags=0x10), Reject.MALFORMED),
        (cmd(101, t, session=SESSION + 1), Reject.SESSION),
        (cmd(100, t), Reject.REPLAYED),
        (cmd(99, t), Reject.OUT_OF_ORDER),
        (cmd(102, t - 400_000), Reject.STALE),  # 0.4 s late, lifetime 0.3 s
    ]
    for packet, want in cases:
        assert r.receive(packet, t)[0] is want, want
    c = r.counters.values
    assert c == {
        "accepted": 1,
        "malformed": 6,
        "foreign": 1,
        "unauthenticated": 1,
        "session": 1,
        "replayed": 1,
        "out_of_order": 1,
        "stale": 1,
    }
    assert r.top == 100 and r.target == pytest.approx((0.1, 0.0))


def test_replay_window_tells_replays_from_reordering():
    r = robot()
    for s in (1, 2, 3, 5, 8):
        assert r.receive(cmd(s, 0), 0)[0] is Reject.ACCEPTED
    assert r.judge(cmd(5, 0), 0)[0] is Reject.REPLAYED
    assert r.judge(cmd(4, 0), 0)[0] is Reject.OUT_OF_ORDER  # never seen, but older
    assert r.receive(cmd(8 + WINDOW + 3, 0), 0)[0] is Reject.ACCEPTED
    assert r.judge(cmd(8, 0), 0)[0] is Reject.OUT_OF_ORDER  # fell out of the window


def test_staleness_needs_no_shared_clock():
    """The robot's clock is 5000 s ahead of the host's and the link has 2 ms of base
    delay: the minimum filter learns the offset; 0.29 s more is fresh, 0.31 s stale."""
    r = robot()
    skew = 5_000_000_000
    assert r.receive(cmd(1, 1_000_000), 1_000_000 + skew + 2_000)[0] is Reject.ACCEPTED
    assert r.receive(cmd(2, 1_100_000), 1_100_000 + skew + 2_000 + 290_000)[0] is Reject.ACCEPTED
    assert r.receive(cmd(3, 1_200_000), 1_200_000 + skew + 2_000 + 310_000)[0] is Reject.STALE
    # A faster packet lowers the base delay at once.
    assert r.receive(cmd(4, 1_300_000), 1_300_000 + skew + 500)[0] is Reject.ACCEPTED
    assert r.offset == skew + 500


def test_drift_of_the_clocks_is_allowed_at_200_ppm():
    """A host clock running 150 ppm slow over 1000 s of commands stays fresh."""
    r = robot()
    for k in range(1, 10_001):
        host = k * 100_000  # every 0.1 s
        robot_now = int(host * 1.00015)
        assert r.receive(cmd(k, host), robot_now)[0] is Reject.ACCEPTED, k


def test_hello_moves_nothing_and_reveals_the_session():
    r = robot()
    verdict, reply = r.receive(cmd(7, 0, v=0.15, session=0, flags=Flag.HELLO), 0)
    assert verdict is Reject.HELLO and r.target == (0.0, 0.0) and r.deadline_us is None
    assert decode_status(KEY, reply).session == SESSION
    assert r.receive(cmd(8, 0, session=0, flags=Flag.HELLO), 10_000)[1] is None  # 20/s at most


def test_wrong_key_gets_a_rate_limited_nack():
    r = robot()
    v1, n1 = r.receive(cmd(1, 0, key=bytes(32)), 0)
    v2, n2 = r.receive(cmd(2, 0, key=bytes(32)), 100_000)
    assert v1 is v2 is Reject.UNAUTHENTICATED
    assert len(n1) == NACK_SIZE and decode_nack(n1) == (1, Reject.UNAUTHENTICATED) and n2 is None


def test_watchdog_stops_within_the_lifetime():
    """Commands of lifetime 0.3 s, then silence: the motors run until the step that
    would pass the lifetime and are stopped from it on (5 ms steps)."""
    r = robot()
    r.receive(cmd(1, 0, v=0.1), 0)
    dt, t, last_running = 0.005, 0, None
    while t < 600_000:
        v, _ = r.tick(t, dt)
        if v != 0.0:
            last_running = t
        t += 5_000
    assert last_running == 295_000  # its step ends at 0.300 s
    assert r.watchdog_stopped and r.out == (0.0, 0.0)
    assert decode_status(KEY, r.status_packet(t, 1)).watchdog


def test_robot_side_limits_and_ramp():
    """v and w are clipped to the robot's box whatever is sent, and reached within the
    ramp: a_max 1 m/s^2 takes 0.1 s from 0 to 0.1 m/s."""
    r = robot(v_max=0.15, w_max=0.4, a_max=1.0, alpha_max=4.0)
    r.receive(cmd(1, 0, v=5.0, w=-9.0, lifetime=1.0), 0)
    assert r.target == pytest.approx((0.15, -0.4)) and r.clipped
    outs = [r.tick(k * 5_000, 0.005) for k in range(40)]
    assert outs[0] == pytest.approx((0.005, -0.02))
    assert max(abs(o[0]) for o in outs) == pytest.approx(0.15)
    assert min(o[1] for o in outs) == pytest.approx(-0.4)
    steps = [abs(b[0] - a[0]) for a, b in zip(outs, outs[1:], strict=False)]
    assert max(steps) <= 1.0 * 0.005 + 1e-12
    # A stop command stops at once, without the ramp.
    r.receive(cmd(2, 0, flags=Flag.STOP, lifetime=1.0), 200_000)
    assert r.tick(200_000, 0.005) == (0.0, 0.0)


def _captured(ep: RobotEndpoint, n: int = 200) -> list[bytes]:
    out = []
    for k in range(1, n + 1):
        p = cmd(1000 + k, k * 1000, v=0.0, w=0.0)
        assert ep.receive(p, k * 1000)[0] is Reject.ACCEPTED
        out.append(p)
    return out


def test_ten_thousand_hostile_packets_are_rejected_counted_and_move_nothing():
    ep = robot()
    captured = _captured(ep)
    old = [cmd(5, 0, v=0.1, session=SESSION ^ 0xFFFF)]
    ep.tick(10_000_000, 0.005)  # long after: the watchdog has stopped it
    before = dict(ep.counters.values)
    packets = fuzz_packets(KEY, 1, captured, old, 10_000, seed=1)
    assert len(packets) == 10_000
    mismatched = []
    t = 10_000_000
    for kind, want, p in packets:
        t += 100
        got, _ = ep.receive(p, t)
        if got is not want:
            mismatched.append((kind, want, got))
        assert ep.tick(t, 0.0001) == (0.0, 0.0)
    assert not mismatched, mismatched[:5]
    after = ep.counters.values
    assert after["accepted"] == before["accepted"]
    rejected = sum(after[k] - before[k] for k in after if k != "accepted")
    assert rejected == 10_000
    for kind in ("malformed", "foreign", "unauthenticated", "session", "replayed", "out_of_order"):
        assert after[kind] - before[kind] > 0, kind


def test_key_file_and_environment(tmp_path, monkeypatch):
    f = tmp_path / "rig.key"
    f.write_text("ab" * 32 + "\n")
    assert load_key(f) == bytes([0xAB]) * 32
    with pytest.raises(InputError, match="key file .*missing.key: not found"):
        load_key(tmp_path / "missing.key")
    (tmp_path / "short.key").write_text("abcd")
    with pytest.raises(InputError, match="2 bytes, at least 16"):
        load_key(tmp_path / "short.key")
    (tmp_path / "bad.key").write_text("not hex")
    with pytest.raises(InputError, match="not a hex string"):
        load_key(tmp_path / "bad.key")
    monkeypatch.setenv("TH_TEST_KEY", "cd" * 16)
    assert load_key(None, "TH_TEST_KEY") == bytes([0xCD]) * 16
    with pytest.raises(InputError, match="TH_UNSET_KEY: not set"):
        load_key(None, "TH_UNSET_KEY")
