"""Robot links, host side: a :class:`RobotLink` sends ``(v, w)`` to each robot and hears
its status; :class:`UdpLink` (one address per robot) and :class:`SerialLink` (one
radio for both, pyserial) move the packets of :mod:`.protocol`.

A link is opened with a handshake: it sends each robot a hello (a signed stop that
moves nothing) until the robot answers with a status, which gives the robot's session
(its boot nonce); commands carry that session. A robot that never answers, refuses our
signature (its key differs) or whose port refuses the packets is an
:class:`~tubeherd.errors.InputError` naming the robot and its address.
"""

from __future__ import annotations

import math
import socket
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

from tubeherd.errors import InputError
from tubeherd.plants.hardware.protocol import (
    Flag,
    FrameReader,
    Kind,
    Reject,
    Status,
    WireCommand,
    cobs_encode,
    decode_nack,
    decode_status,
    encode_command,
)

__all__ = ["LinkStats", "PacketLink", "RobotLink", "SerialLink", "UdpLink"]


@runtime_checkable
class RobotLink(Protocol):
    """What the live plant needs of a link to the two robots."""

    robots: tuple[int, ...]

    def open(self, timeout: float) -> None:
        """The handshake with every robot; InputError naming a robot that fails it."""
        ...

    def send(self, robot: int, v: float, w: float, *, stop: bool = False) -> int:
        """Send robot ``robot`` the command (v, w) (m/s, rad/s); its sequence number."""
        ...

    def poll(self) -> None:
        """Read whatever the robots sent (never blocks)."""
        ...

    def status(self, robot: int) -> Status | None:
        """The robot's last status."""
        ...

    def last_heard(self, robot: int) -> float | None:
        """When (host clock, s) the robot's last status arrived."""
        ...

    def fileno_list(self) -> list[int]:
        """File descriptors that become readable when a robot sent something."""
        ...

    def describe(self, robot: int) -> str:
        """The robot's address, for messages."""
        ...

    def close(self) -> None: ...


@dataclass
class LinkStats:
    """What a link counted."""

    sent: int = 0
    statuses: int = 0
    nacks: int = 0
    bad_packets: int = 0  # from the robots' side: unsigned, wrongly signed or torn
    refused: int = 0
    sessions: int = 0  # session changes after the first (a robot rebooted)


class PacketLink:
    """The protocol's host side over a transport; subclasses move the bytes.

    Parameters
    ----------
    key : bytes
        The rig's key.
    robots : sequence of int
        The robots' ids.
    lifetime : float
        The lifetime of each command, s (the robot stops when it runs out).
    clock : callable
        The host clock, s (monotonic).
    """

    def __init__(
        self,
        key: bytes,
        robots: Sequence[int],
        lifetime: float = 0.3,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.key = key
        self.robots = tuple(robots)
        self.lifetime = float(lifetime)
        self.clock = clock
        # Sequence numbers start at the wall clock in µs: a restarted host is newer.
        self._seq = time.time_ns() // 1000
        self._first_seq = self._seq
        self._session: dict[int, int] = {}
        self._status: dict[int, Status] = {}
        self._heard: dict[int, float] = {}
        self._hellos: set[int] = set()
        self._refused: dict[int, int] = dict.fromkeys(self.robots, 0)
        self._nacked: dict[int, int] = dict.fromkeys(self.robots, 0)
        self._lock = threading.RLock()  # a signal handler may send while main sends
        self.stats = LinkStats()

    # ------------------------------------------------------------- transport

    def _write(self, robot: int, packet: bytes) -> None:
        raise NotImplementedError

    def _read(self) -> list[tuple[int | None, bytes]]:
        """Packets received, each with the robot it came from where the transport knows."""
        raise NotImplementedError

    def fileno_list(self) -> list[int]:
        raise NotImplementedError

    def describe(self, robot: int) -> str:
        raise NotImplementedError

    def close(self) -> None:
        pass

    # -------------------------------------------------------------- protocol

    def send(
        self, robot: int, v: float, w: float, *, stop: bool = False, hello: bool = False
    ) -> int:
        with self._lock:
            self._seq += 1
            seq = self._seq
            flags = (Flag.STOP if stop else 0) | (Flag.HELLO if hello else 0)
            packet = encode_command(
                self.key,
                WireCommand(
                    robot=robot,
                    seq=seq,
                    session=0 if hello else self._session.get(robot, 0),
                    send_time_us=int(self.clock() * 1e6),
                    v=0.0 if hello else float(v),
                    w=0.0 if hello else float(w),
                    lifetime=self.lifetime,
                    flags=flags,
                ),
            )
            if hello:
                self._hellos.add(seq)
            try:
                self._write(robot, packet)
                self.stats.sent += 1
            except ConnectionRefusedError:
                self._refused[robot] += 1
                self.stats.refused += 1
            except OSError:
                self.stats.refused += 1
                self._refused[robot] += 1
        return seq

    def stop_all(self, repeat: int = 3) -> None:
        """Send every robot a stop ``repeat`` times (a lost packet is not the end of it)."""
        for _ in range(repeat):
            for r in self.robots:
                self.send(r, 0.0, 0.0, stop=True)

    def poll(self) -> None:
        for robot, packet in self._read():
            self._take(robot, packet)

    def _take(self, robot: int | None, packet: bytes) -> None:
        if len(packet) >= 4 and packet[:2] == b"TH" and packet[3] == Kind.NACK:
            nack = decode_nack(packet)
            if nack is not None and nack[1] is Reject.UNAUTHENTICATED and nack[0] in self._nacked:
                self._nacked[nack[0]] += 1
                self.stats.nacks += 1
            else:
                self.stats.bad_packets += 1
            return
        s = decode_status(self.key, packet)
        if s is None or s.robot not in self.robots or (robot is not None and s.robot != robot):
            self.stats.bad_packets += 1
            return
        if s.ack_seq < self._first_seq:
            self.stats.bad_packets += 1  # answers a packet of an earlier host: a replay
            return
        known = self._session.get(s.robot)
        if s.session != known:
            if s.ack_seq not in self._hellos:
                return  # a new session is only learnt from the answer to our hello
            if known is not None:
                self.stats.sessions += 1
            self._session[s.robot] = s.session
        self._status[s.robot] = s
        self._heard[s.robot] = self.clock()
        self.stats.statuses += 1

    def status(self, robot: int) -> Status | None:
        return self._status.get(robot)

    def last_heard(self, robot: int) -> float | None:
        return self._heard.get(robot)

    def session(self, robot: int) -> int | None:
        return self._session.get(robot)

    def open(self, timeout: float = 2.0, key_source: str = "the key") -> None:
        """Hello every robot (every 0.1 s) until each answers, for at most ``timeout`` s
        (again on a link already open: each robot must answer anew)."""
        import selectors

        sel = selectors.DefaultSelector()
        for fd in self.fileno_list():
            sel.register(fd, selectors.EVENT_READ)
        try:
            start = self.clock()
            end = start + timeout
            next_hello = 0.0
            while True:
                now = self.clock()
                missing = [
                    r
                    for r in self.robots
                    if r not in self._session or self._heard.get(r, -math.inf) < start
                ]
                if not missing:
                    return
                if now >= end:
                    break
                if now >= next_hello:
                    for r in missing:
                        self.send(r, 0.0, 0.0, hello=True)
                    next_hello = now + 0.1
                sel.select(max(0.0, min(next_hello, end) - self.clock()))
                self.poll()
        finally:
            sel.close()
        r = missing[0]
        where = f"robot {r} at {self.describe(r)}"
        if self._refused[r]:
            raise InputError(f"{where}: nothing listens there (connection refused)")
        if self._nacked[r] or self.stats.bad_packets:
            raise InputError(
                f"{where} refuses our packets as wrongly signed: {key_source} does not "
                "match the robot's key"
            )
        raise InputError(
            f"{where} never answered (no status within {timeout:g} s): is it on, and is the address right?"
        )


class UdpLink(PacketLink):
    """Each robot at its own UDP address (a connected socket per robot)."""

    def __init__(
        self,
        key: bytes,
        addresses: Mapping[int, tuple[str, int]],
        lifetime: float = 0.3,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        super().__init__(key, list(addresses), lifetime, clock)
        self.addresses = dict(addresses)
        self._socks: dict[int, socket.socket] = {}
        try:
            for r, (host, port) in self.addresses.items():
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                s.setblocking(False)
                self._socks[r] = s
                s.connect((host, port))
        except OSError as e:
            self.close()
            raise InputError(
                f"robot {r} at {host}:{port}: cannot be reached ({e.strerror or e})"
            ) from None
        self._by_fd = {s.fileno(): r for r, s in self._socks.items()}

    def _write(self, robot: int, packet: bytes) -> None:
        self._socks[robot].send(packet)

    def _read(self) -> list[tuple[int | None, bytes]]:
        out: list[tuple[int | None, bytes]] = []
        for r, s in self._socks.items():
            for _ in range(256):
                try:
                    out.append((r, s.recv(2048)))
                except BlockingIOError:
                    break
                except ConnectionRefusedError:
                    self._refused[r] += 1
                    self.stats.refused += 1
                    break
                except OSError:
                    break
        return out

    def fileno_list(self) -> list[int]:
        return [s.fileno() for s in self._socks.values()]

    def describe(self, robot: int) -> str:
        host, port = self.addresses[robot]
        return f"{host}:{port} (udp)"

    def close(self) -> None:
        for s in self._socks.values():
            s.close()
        self._socks = {}


def _serial() -> Any:
    try:
        import serial
    except ImportError:
        raise InputError("the serial link needs pyserial: pip install 'tubeherd[robots]'") from None
    return serial


class SerialLink(PacketLink):
    """Both robots behind one serial radio (pyserial; COBS frames, each robot takes its
    own id's packets). ``port`` is a device or a pyserial URL (``loop://``)."""

    def __init__(
        self,
        key: bytes,
        robots: Sequence[int],
        port: str,
        baudrate: int = 115200,
        lifetime: float = 0.3,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        super().__init__(key, robots, lifetime, clock)
        serial = _serial()
        self.port_name = port
        try:
            self.port = serial.serial_for_url(port, baudrate=baudrate, timeout=0, write_timeout=0.5)
        except (serial.SerialException, OSError, ValueError) as e:
            raise InputError(f"serial port {port}: cannot be opened ({_reason(e)})") from None
        self._frames = FrameReader()

    def _write(self, robot: int, packet: bytes) -> None:
        self.port.write(cobs_encode(packet))

    def _read(self) -> list[tuple[int | None, bytes]]:
        from tubeherd.plants.hardware.protocol import cobs_decode

        try:
            data = self.port.read(self.port.in_waiting or 0) if self.port.in_waiting else b""
        except OSError:
            return []
        out: list[tuple[int | None, bytes]] = []
        for frame in self._frames.feed(data):
            packet = cobs_decode(frame)
            if packet is None:
                self.stats.bad_packets += 1
            else:
                out.append((None, packet))
        return out

    def fileno_list(self) -> list[int]:
        try:
            return [self.port.fileno()]
        except Exception:  # noqa: BLE001 - a URL port without a descriptor
            return []

    def describe(self, robot: int) -> str:
        return f"{self.port_name} (serial)"

    def close(self) -> None:
        try:
            self.port.close()
        except Exception:  # noqa: BLE001
            pass


def _reason(e: BaseException) -> str:
    text = str(e)
    for marker in ("] ", ": "):
        if marker in text and len(text) > 80:
            text = text.split(marker, 1)[1]
    return " ".join(text.split())[:160]
