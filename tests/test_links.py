"""The host's links on real descriptors: UDP on loopback against robot endpoints served
by a thread, and serial through pyserial on a pseudo-terminal pair (and loop://);
the handshake's messages for a refused port, a silent robot and a wrong key."""

from __future__ import annotations

import os
import select
import socket
import threading
import time
import tty

import pytest

from tubeherd.errors import InputError
from tubeherd.plants.hardware.links import SerialLink, UdpLink
from tubeherd.plants.hardware.protocol import (
    FrameReader,
    Reject,
    RobotEndpoint,
    cobs_decode,
    cobs_encode,
    decode_command,
)

KEY = bytes(range(32))


def free_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


class UdpRobots:
    """Robot endpoints on loopback UDP ports, served by a thread for at most 10 s."""

    def __init__(self, key=KEY, answer=True):
        self.eps = {r: RobotEndpoint(r, key, 1000 + r) for r in (1, 2)}
        self.socks = {}
        for r in (1, 2):
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.bind(("127.0.0.1", 0))
            self.socks[r] = s
        self.answer = answer
        self.verdicts: list[tuple[int, Reject]] = []
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._run, daemon=True)
        self._t.start()

    @property
    def addresses(self):
        return {r: s.getsockname() for r, s in self.socks.items()}

    def _run(self):
        end = time.monotonic() + 10
        while not self._stop.is_set() and time.monotonic() < end:
            ready, _, _ = select.select(list(self.socks.values()), [], [], 0.02)
            for s in ready:
                r = next(k for k, v in self.socks.items() if v is s)
                packet, addr = s.recvfrom(2048)
                verdict, reply = self.eps[r].receive(packet, int(time.monotonic() * 1e6))
                self.verdicts.append((r, verdict))
                if reply is not None and self.answer:
                    s.sendto(reply, addr)

    def close(self):
        self._stop.set()
        self._t.join()
        for s in self.socks.values():
            s.close()


def test_udp_handshake_commands_and_statuses():
    robots = UdpRobots()
    link = UdpLink(KEY, robots.addresses, lifetime=0.3)
    try:
        link.open(2.0)
        assert link.session(1) == 1001 and link.session(2) == 1002
        for k in range(20):
            link.send(1, 0.05 + 0.001 * k, 0.1)
            link.send(2, -0.05, -0.1)
        deadline = time.monotonic() + 2
        while time.monotonic() < deadline and link.stats.statuses < 42:
            select.select(link.fileno_list(), [], [], 0.05)
            link.poll()
        s1, s2 = link.status(1), link.status(2)
        assert s1.counters["accepted"] == 20 and s2.counters["accepted"] == 20
        assert robots.eps[1].target[0] == pytest.approx(0.069, abs=1e-6)
        assert robots.eps[2].target == pytest.approx((-0.05, -0.1))
        assert link.last_heard(1) is not None
        link.stop_all()
        time.sleep(0.1)
        assert robots.eps[1].target == (0.0, 0.0) and robots.eps[1].out == (0.0, 0.0)
    finally:
        link.close()
        robots.close()
    assert all(v in (Reject.ACCEPTED, Reject.HELLO) for _, v in robots.verdicts)


def test_udp_refused_port_is_named():
    port = free_port()
    link = UdpLink(KEY, {1: ("127.0.0.1", port), 2: ("127.0.0.1", free_port())})
    with pytest.raises(InputError, match=f"robot 1 at 127.0.0.1:{port} \\(udp\\): nothing listens"):
        link.open(0.5)
    link.close()


def test_udp_silent_robot_is_named():
    robots = UdpRobots(answer=False)
    link = UdpLink(KEY, robots.addresses)
    try:
        with pytest.raises(
            InputError, match="robot 1 at .* never answered \\(no status within 0.5 s\\)"
        ):
            link.open(0.5)
    finally:
        link.close()
        robots.close()


def test_udp_wrong_key_is_named():
    robots = UdpRobots(key=bytes(32))
    link = UdpLink(KEY, robots.addresses)
    try:
        with pytest.raises(InputError, match="wrongly signed: the key in k.txt does not match"):
            link.open(0.5, key_source="the key in k.txt")
    finally:
        link.close()
        robots.close()
    assert robots.eps[1].counters.values["unauthenticated"] >= 1
    assert robots.eps[1].counters.values["accepted"] == 0


class PtyRobots:
    """Both robots on the master side of a pseudo-terminal (a radio), for at most 10 s."""

    def __init__(self):
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)
        self.path = os.ttyname(self.slave)
        self.eps = {r: RobotEndpoint(r, KEY, 2000 + r) for r in (1, 2)}
        self.frames = FrameReader()
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._run, daemon=True)
        self._t.start()

    def _run(self):
        end = time.monotonic() + 10
        while not self._stop.is_set() and time.monotonic() < end:
            ready, _, _ = select.select([self.master], [], [], 0.02)
            if not ready:
                continue
            for frame in self.frames.feed(os.read(self.master, 4096)):
                packet = cobs_decode(frame)
                c = decode_command(packet) if packet else None
                r = c.robot if c is not None and c.robot in self.eps else 1
                _, reply = self.eps[r].receive(packet or b"", int(time.monotonic() * 1e6))
                if reply is not None:
                    os.write(self.master, cobs_encode(reply))

    def close(self):
        self._stop.set()
        self._t.join()
        os.close(self.master)
        os.close(self.slave)


def test_serial_link_over_a_pty_pair():
    pytest.importorskip("serial")
    robots = PtyRobots()
    link = SerialLink(KEY, (1, 2), robots.path)
    try:
        link.open(2.0)
        assert link.session(1) == 2001 and link.session(2) == 2002
        for _ in range(10):
            link.send(1, 0.1, 0.0)
            link.send(2, 0.0, 0.3)
        deadline = time.monotonic() + 2
        while time.monotonic() < deadline and link.stats.statuses < 22:
            select.select(link.fileno_list(), [], [], 0.05)
            link.poll()
        assert link.status(1).counters["accepted"] == 10
        assert link.status(2).counters["accepted"] == 10
        assert robots.eps[2].target == pytest.approx((0.0, 0.3))
        assert robots.eps[1].counters.values["foreign"] == 0  # each frame judged by its robot
    finally:
        link.close()
        robots.close()


def test_serial_framing_through_pyserial_loop():
    serial = pytest.importorskip("serial")
    port = serial.serial_for_url("loop://", timeout=0.5)
    packets = [bytes(range(256))[:n] for n in (0, 1, 68, 116, 255)] + [b"\x00" * 20]
    for p in packets:
        port.write(cobs_encode(p))
    data = port.read(sum(len(cobs_encode(p)) for p in packets))
    port.close()
    frames = FrameReader().feed(data)
    assert [cobs_decode(f) for f in frames] == packets


def test_serial_missing_port_is_named():
    pytest.importorskip("serial")
    with pytest.raises(InputError, match="serial port /dev/ttyNOPE0: cannot be opened"):
        SerialLink(KEY, (1, 2), "/dev/ttyNOPE0")
