"""The stand-in's camera on the wire: observation packets (the ideal observation the
simulation gives, signed like every packet of :mod:`.protocol`) and the host's client,
:class:`StandInCamera`.

The host subscribes (a signed request, repeated every second); the source then sends
it every frame. A frame carries the source's time stamp and how long before sending
it was captured (on the source's own clock), so that the host can date it on its own
clock without a shared clock: capture = arrival - that age (network delay not
counted, a fraction of a millisecond on a LAN).
"""

from __future__ import annotations

import socket
import struct
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from tubeherd.core import Observation
from tubeherd.errors import InputError
from tubeherd.plants.hardware.protocol import MAGIC, TAG, VERSION, Kind, _verify, sign
from tubeherd.scenario.checks import obstacle_pieces
from tubeherd.scenario.schema import Scenario

__all__ = [
    "MAX_OBSERVATION_BYTES",
    "Frame",
    "StandInCamera",
    "decode_observation",
    "decode_subscribe",
    "encode_observation",
    "encode_subscribe",
]

#: Largest observation packet, bytes (loopback or a LAN; a larger outline is thinned).
MAX_OBSERVATION_BYTES = 8192
# magic, version, type, reserved, m, n_objects, reserved, seq, age µs, t
_HEAD = struct.Struct("<2sBBBBBxQId")
_SUB = struct.Struct("<2sBBxxxxQQ")  # magic, version, type, seq, send time µs


@dataclass(frozen=True)
class Frame:
    """One decoded observation packet."""

    seq: int
    age_us: int
    t: float
    robots: np.ndarray
    markers: np.ndarray
    objects: tuple[np.ndarray, ...]


def encode_observation(key: bytes, seq: int, obs: Observation, age_us: int = 0) -> bytes:
    """The signed packet of an observation's moving parts (robots, markers, objects)."""
    objects = list(obs.objects)
    while True:
        counts = [len(o) for o in objects]
        size = _HEAD.size + 2 * len(counts) + 8 * (6 + obs.markers.size + 2 * sum(counts)) + TAG
        if size <= MAX_OBSERVATION_BYTES:
            break
        objects = [o[::2] for o in objects]  # thin the outlines until the packet fits
    head = _HEAD.pack(
        MAGIC, VERSION, Kind.OBSERVATION, 0, len(obs.markers), len(objects), seq, age_us, obs.t
    )
    body = head + struct.pack(f"<{len(counts)}H", *counts)
    arrays = [np.asarray(obs.robots, float).ravel(), np.asarray(obs.markers, float).ravel()]
    arrays += [np.asarray(o, float).ravel() for o in objects]
    return sign(key, body + np.concatenate(arrays).astype("<f8").tobytes())


def decode_observation(key: bytes, packet: bytes) -> Frame | None:
    """A signed observation packet's frame, or None for anything else."""
    if len(packet) < _HEAD.size + TAG or len(packet) > MAX_OBSERVATION_BYTES:
        return None
    if not _verify(key, packet):
        return None
    magic, ver, kind, _, m, n_obj, seq, age_us, t = _HEAD.unpack_from(packet)
    if magic != MAGIC or ver != VERSION or kind != Kind.OBSERVATION or n_obj < 1:
        return None
    off = _HEAD.size
    if len(packet) < off + 2 * n_obj + TAG:
        return None
    counts = struct.unpack_from(f"<{n_obj}H", packet, off)
    off += 2 * n_obj
    n = 6 + 2 * m + 2 * sum(counts)
    if len(packet) != off + 8 * n + TAG:
        return None
    x = np.frombuffer(packet, dtype="<f8", count=n, offset=off).astype(float)
    robots = x[:6].reshape(2, 3)
    markers = x[6 : 6 + 2 * m].reshape(m, 2)
    objects, i = [], 6 + 2 * m
    for k in counts:
        objects.append(x[i : i + 2 * k].reshape(k, 2))
        i += 2 * k
    if not (np.all(np.isfinite(robots)) and all(np.all(np.isfinite(o)) for o in objects)):
        return None
    return Frame(seq, age_us, t, robots, markers, tuple(objects))


def encode_subscribe(key: bytes, seq: int, send_time_us: int) -> bytes:
    return sign(key, _SUB.pack(MAGIC, VERSION, Kind.SUBSCRIBE, seq, send_time_us))


def decode_subscribe(key: bytes, packet: bytes) -> int | None:
    """The sequence number of a signed subscription request, or None."""
    if len(packet) != _SUB.size + TAG or not _verify(key, packet):
        return None
    magic, ver, kind, seq, _ = _SUB.unpack_from(packet)
    if magic != MAGIC or ver != VERSION or kind != Kind.SUBSCRIBE:
        return None
    return seq


class StandInCamera:
    """The host's end of the stand-in's camera stream: the newest frame as an
    :class:`Observation` (the static scene comes from the scenario).

    Parameters
    ----------
    key : bytes
    address : (str, int)
        The stream's source.
    scenario : Scenario
        The arena, receptacle and obstacles of the observations.
    clock : callable
        The host clock, s.
    """

    def __init__(
        self,
        key: bytes,
        address: tuple[str, int],
        scenario: Scenario,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.key, self.address, self.clock = key, address, clock
        self._obstacles = tuple(
            np.asarray(p, dtype=float) for ob in scenario.obstacles for p in obstacle_pieces(ob)
        )
        self._receptacle = scenario.receptacle.rect
        self._arena = scenario.arena.rect
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.setblocking(False)
        try:
            self._sock.connect(address)
        except OSError as e:
            self._sock.close()
            raise InputError(
                f"camera at {address[0]}:{address[1]}: cannot be reached ({e.strerror or e})"
            ) from None
        self._seq = time.time_ns() // 1000
        self._next_subscribe = 0.0
        self.refused = 0
        self.frames = 0
        self.bad = 0
        self.out_of_order = 0
        self.latest: Frame | None = None
        self.latest_capture: float | None = None  # host clock, s

    def describe(self) -> str:
        return f"{self.address[0]}:{self.address[1]} (udp)"

    def fileno(self) -> int:
        return self._sock.fileno()

    def subscribe_if_due(self) -> None:
        """Renew the subscription (once a second)."""
        now = self.clock()
        if now < self._next_subscribe:
            return
        self._next_subscribe = now + 1.0
        self._seq += 1
        try:
            self._sock.send(encode_subscribe(self.key, self._seq, int(now * 1e6)))
        except OSError:
            self.refused += 1

    def poll(self) -> None:
        for _ in range(256):
            try:
                packet = self._sock.recv(MAX_OBSERVATION_BYTES + 1)
            except BlockingIOError:
                return
            except ConnectionRefusedError:
                self.refused += 1
                return
            except OSError:
                return
            frame = decode_observation(self.key, packet)
            if frame is None:
                self.bad += 1
                continue
            if self.latest is not None and frame.seq <= self.latest.seq:
                self.out_of_order += 1
                continue
            self.frames += 1
            self.latest = frame
            self.latest_capture = self.clock() - frame.age_us * 1e-6

    def observation(self, t: float, age: float) -> Observation | None:
        """The newest frame as an observation stamped ``t`` (mission time) and ``age``."""
        f = self.latest
        if f is None:
            return None
        return Observation(
            t=t,
            robots=f.robots.copy(),
            markers=f.markers.copy(),
            objects=tuple(o.copy() for o in f.objects),
            obstacles=self._obstacles,
            receptacle=self._receptacle,
            arena=self._arena,
            age={"frame": age, "robots": age, "markers": age, "objects": age},
        )

    def close(self) -> None:
        self._sock.close()
