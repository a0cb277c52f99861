"""The firmware's portable core (firmware/core, plain C) built for this machine with
gcc and driven through ctypes: SHA-256 and HMAC against the standard library, COBS
against the Python framing, and the robot side's rules, counters, outputs and
watchdog against :class:`RobotEndpoint` on the same packets (a differential test).
The Arduino sketch around the core (firmware/mona) is not built here."""

from __future__ import annotations

import ctypes
import hashlib
import hmac
import shutil
import subprocess

import numpy as np
import pytest

from tubeherd.plants.hardware.fuzz import fuzz_packets
from tubeherd.plants.hardware.protocol import (
    COUNTER_NAMES,
    Flag,
    Reject,
    RobotEndpoint,
    RobotLimits,
    cobs_encode,
    decode_status,
)

from .conftest import ROOT
from .test_protocol import KEY, SESSION, cmd

CORE = ROOT / "firmware" / "core"


class Limits(ctypes.Structure):
    _fields_ = [(n, ctypes.c_float) for n in ("v_max", "w_max", "a_max", "alpha_max")]


@pytest.fixture(scope="module")
def lib(tmp_path_factory):
    gcc = shutil.which("gcc") or shutil.which("cc")
    if gcc is None:
        pytest.skip("no C compiler: the firmware core is not tested")
    out = tmp_path_factory.mktemp("firmware") / "libthrobot.so"
    subprocess.run(
        [
            gcc,
            "-std=c99",
            "-O2",
            "-Wall",
            "-Wextra",
            "-Werror",
            "-pedantic",
            "-shared",
            "-fPIC",
            "-o",
            str(out),
            str(CORE / "th_robot.c"),
            str(CORE / "th_sha256.c"),
            "-lm",
        ],
        check=True,
        capture_output=True,
    )
    lib = ctypes.CDLL(str(out))
    lib.th_robot_sizeof.restype = ctypes.c_size_t
    lib.th_robot_init.argtypes = [
        ctypes.c_void_p,
        ctypes.c_uint8,
        ctypes.c_char_p,
        ctypes.c_size_t,
        ctypes.c_uint32,
        Limits,
    ]
    lib.th_robot_receive.argtypes = [
        ctypes.c_void_p,
        ctypes.c_char_p,
        ctypes.c_size_t,
        ctypes.c_uint64,
        ctypes.c_char_p,
        ctypes.POINTER(ctypes.c_size_t),
    ]
    lib.th_robot_tick.argtypes = [
        ctypes.c_void_p,
        ctypes.c_uint64,
        ctypes.c_float,
        ctypes.POINTER(ctypes.c_float),
        ctypes.POINTER(ctypes.c_float),
    ]
    lib.th_robot_counters.argtypes = [ctypes.c_void_p, ctypes.POINTER(ctypes.c_uint32)]
    lib.th_hmac_sha256.argtypes = [
        ctypes.c_char_p,
        ctypes.c_size_t,
        ctypes.c_char_p,
        ctypes.c_size_t,
        ctypes.c_char_p,
    ]
    lib.th_sha256.argtypes = [ctypes.c_char_p, ctypes.c_size_t, ctypes.c_char_p]
    lib.th_cobs_encode.argtypes = [ctypes.c_char_p, ctypes.c_size_t, ctypes.c_char_p]
    lib.th_cobs_encode.restype = ctypes.c_size_t
    lib.th_cobs_decode.argtypes = [
        ctypes.c_char_p,
        ctypes.c_size_t,
        ctypes.c_char_p,
        ctypes.c_size_t,
    ]
    lib.th_cobs_decode.restype = ctypes.c_long
    return lib


class CRobot:
    """The C core's robot, with RobotEndpoint's methods."""

    def __init__(self, lib, robot=1, key=KEY, session=SESSION, limits=None):
        self.lib = lib
        self._key = ctypes.create_string_buffer(key, len(key))  # kept alive: the core holds it
        self.mem = ctypes.create_string_buffer(lib.th_robot_sizeof())
        limits = limits or RobotLimits()
        lib.th_robot_init(
            self.mem,
            robot,
            self._key,
            len(key),
            session,
            Limits(limits.v_max, limits.w_max, limits.a_max, limits.alpha_max),
        )

    def receive(self, packet: bytes, now_us: int):
        reply = ctypes.create_string_buffer(200)
        n = ctypes.c_size_t(0)
        v = self.lib.th_robot_receive(self.mem, packet, len(packet), now_us, reply, ctypes.byref(n))
        return Reject(v), (reply.raw[: n.value] or None)

    def tick(self, now_us: int, dt: float):
        v, w = ctypes.c_float(), ctypes.c_float()
        self.lib.th_robot_tick(self.mem, now_us, dt, ctypes.byref(v), ctypes.byref(w))
        return v.value, w.value

    @property
    def counters(self):
        a = (ctypes.c_uint32 * 8)()
        self.lib.th_robot_counters(self.mem, a)
        return dict(zip(COUNTER_NAMES, list(a), strict=True))


def test_sha256_and_hmac_match_the_standard_library(lib):
    rng = np.random.default_rng(0)
    for n in [0, 1, 55, 56, 63, 64, 65, 119, 120, 200, 1000]:
        msg = bytes(rng.integers(0, 256, n, dtype=np.uint8))
        out = ctypes.create_string_buffer(32)
        lib.th_sha256(msg, n, out)
        assert out.raw == hashlib.sha256(msg).digest(), n
        for klen in [0, 16, 32, 64, 65, 100]:
            key = bytes(rng.integers(0, 256, klen, dtype=np.uint8))
            lib.th_hmac_sha256(key, klen, msg, n, out)
            assert out.raw == hmac.new(key, msg, hashlib.sha256).digest(), (n, klen)


def test_cobs_matches_the_python_framing(lib):
    rng = np.random.default_rng(1)
    for n in list(range(0, 20)) + [253, 254, 255, 508, 600]:
        for zeros in (0.0, 0.3, 1.0):
            data = bytes(
                np.where(rng.random(n) < zeros, 0, rng.integers(1, 256, n)).astype(np.uint8)
            )
            out = ctypes.create_string_buffer(n + n // 254 + 2)
            m = lib.th_cobs_encode(data, n, out)
            assert out.raw[:m] == cobs_encode(data), (n, zeros)
            back = ctypes.create_string_buffer(max(n, 1))
            assert lib.th_cobs_decode(out.raw, m - 1, back, max(n, 1)) == n
            assert back.raw[:n] == data
    assert lib.th_cobs_decode(b"\x05ab", 3, ctypes.create_string_buffer(8), 8) == -1


def _same(c_out, py_out):
    assert c_out[0] == pytest.approx(py_out[0], abs=1e-6) and c_out[1] == pytest.approx(
        py_out[1], abs=1e-6
    )


def test_c_core_gives_the_python_endpoints_verdicts_on_a_mixed_stream(lib):
    """Valid commands at varying delays, hellos, stops, stale, replayed, reordered,
    foreign and wrongly signed packets, with motor ticks between: the same verdicts,
    replies, counters and outputs (within float32)."""
    rng = np.random.default_rng(2)
    py, c = RobotEndpoint(1, KEY, SESSION), CRobot(lib)
    t, seq = 1_000_000, 100
    for k in range(3000):
        t += int(rng.integers(1_000, 60_000))
        r = rng.random()
        seq += 1
        host_t = t - int(rng.integers(0, 400_000) if r < 0.1 else rng.integers(500, 3_000))
        if r < 0.6:
            p = cmd(
                seq,
                host_t,
                v=float(rng.uniform(-0.3, 0.3)),
                w=float(rng.uniform(-1, 1)),
                lifetime=float(rng.choice([0.1, 0.3, 1.0])),
            )
        elif r < 0.65:
            p = cmd(seq, host_t, session=0, flags=Flag.HELLO)
        elif r < 0.7:
            p = cmd(seq, host_t, flags=Flag.STOP)
        elif r < 0.8:
            p = cmd(seq - int(rng.integers(1, 100)), host_t)  # replayed or reordered
        elif r < 0.85:
            p = cmd(seq, host_t, robot=2)
        elif r < 0.9:
            p = cmd(seq, host_t, key=bytes(32))
        else:
            p = cmd(seq, host_t, session=SESSION + 1)
        (vp, rp), (vc, rc) = py.receive(p, t), c.receive(p, t)
        assert vp is vc, (k, vp, vc)
        assert (rp is None) == (rc is None), k
        if rp is not None and len(rp) > 8:
            sp, sc = decode_status(KEY, rp), decode_status(KEY, rc)
            assert sc is not None and (sp.ack_seq, sp.session, sp.flags, sp.counters) == (
                sc.ack_seq,
                sc.session,
                sc.flags,
                sc.counters,
            )
        elif rp is not None:
            assert rp == rc
        for _ in range(int(rng.integers(0, 4))):
            t += 5_000
            _same(c.tick(t, 0.005), py.tick(t, 0.005))
    assert c.counters == py.counters.values
    assert py.counters.values["accepted"] > 1000 and py.counters.values["stale"] > 50


def test_c_watchdog_stops_within_the_lifetime(lib):
    c = CRobot(lib)
    c.receive(cmd(1, 0, v=0.1), 0)
    last_running, t = None, 0
    while t < 600_000:
        v, _ = c.tick(t, 0.005)
        if v != 0.0:
            last_running = t
        t += 5_000
    assert last_running == 295_000
    assert lib.th_robot_watchdog_stopped(c.mem) == 1


def test_c_core_rejects_ten_thousand_hostile_packets(lib):
    c = CRobot(lib)
    captured = []
    for k in range(1, 201):
        p = cmd(1000 + k, k * 1000, v=0.0)
        assert c.receive(p, k * 1000)[0] is Reject.ACCEPTED
        captured.append(p)
    old = [cmd(5, 0, v=0.1, session=SESSION ^ 0xFFFF)]
    t = 10_000_000
    c.tick(t, 0.005)
    wrong = 0
    for _, want, p in fuzz_packets(KEY, 1, captured, old, 10_000, seed=3):
        t += 100
        wrong += c.receive(p, t)[0] is not want
        assert c.tick(t, 0.0001) == (0.0, 0.0)
    assert wrong == 0
    n = c.counters
    assert n["accepted"] == 200 and sum(v for k, v in n.items() if k != "accepted") == 10_000


def test_core_headers_compile_as_cpp_for_the_sketch():
    gxx = shutil.which("g++")
    if gxx is None:
        pytest.skip("no C++ compiler")
    for h in ("th_robot.h", "th_sha256.h"):
        subprocess.run([gxx, "-std=c++11", "-fsyntax-only", "-x", "c++", str(CORE / h)], check=True)


def test_core_builds_for_the_monas_atmega328p(tmp_path):
    """Where avr-gcc is installed (Debian: gcc-avr avr-libc): the core fits the Mona's
    32 KB of flash with room to spare."""
    avr = shutil.which("avr-gcc")
    if avr is None:
        pytest.skip("no avr-gcc (apt-get install gcc-avr avr-libc): the AVR build is not checked")
    sizes = 0
    for src in ("th_robot.c", "th_sha256.c"):
        obj = tmp_path / (src + ".o")
        subprocess.run(
            [
                avr,
                "-mmcu=atmega328p",
                "-Os",
                "-std=c99",
                "-Wall",
                "-Wextra",
                "-Werror",
                "-c",
                str(CORE / src),
                "-o",
                str(obj),
            ],
            check=True,
        )
        out = subprocess.run(
            [shutil.which("avr-size") or "avr-size", str(obj)],
            check=True,
            capture_output=True,
            text=True,
        ).stdout
        sizes += int(out.splitlines()[1].split()[0])
    assert 2_000 < sizes < 16_000
