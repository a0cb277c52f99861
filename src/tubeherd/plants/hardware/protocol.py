"""The robot link's wire protocol, version 1 (``docs/protocol.md``): packets, their
HMAC-SHA256 tags, COBS framing for serial, and the robot side's acceptance rules and
watchdog (:class:`RobotEndpoint`, mirrored in C by ``firmware/core``).

Every packet starts with the magic ``TH``, the version and its type, and ends with a
32-byte HMAC-SHA256 tag over everything before it. All fields are little-endian.
A command (host to robot) carries the robot id, its lifetime, a sequence number, the
robot's session (its boot nonce, learnt from a status), the host's send time and the
velocities (v, w). The robot accepts a command only when it is well formed, signed
with the rig's key, of the robot's session, newer than every command accepted before
and no older than its lifetime; each kind of rejection is counted. It stops when no
valid command arrived within the lifetime of the last one (the watchdog).
"""

from __future__ import annotations

import hashlib
import hmac
import math
import os
import struct
from dataclasses import dataclass, field
from enum import IntEnum
from pathlib import Path

from tubeherd.errors import InputError

__all__ = [
    "COMMAND_SIZE",
    "MAGIC",
    "MAX_LIFETIME",
    "NACK_SIZE",
    "STATUS_SIZE",
    "VERSION",
    "Counters",
    "Flag",
    "Kind",
    "Reject",
    "RobotEndpoint",
    "RobotLimits",
    "Status",
    "StatusFlag",
    "WireCommand",
    "cobs_decode",
    "cobs_encode",
    "decode_command",
    "decode_nack",
    "decode_status",
    "encode_command",
    "encode_nack",
    "encode_status",
    "load_key",
    "sign",
]

MAGIC = b"TH"
VERSION = 1
TAG = 32
#: The longest lifetime a command may carry, s (a robot refuses longer ones).
MAX_LIFETIME = 1.0
#: The drift of a robot's clock against the host's that staleness allows for, 1 (200 ppm).
DRIFT = 200e-6
#: Bits of the replay window (sequence numbers remembered below the newest).
WINDOW = 64


class Kind(IntEnum):
    """Packet types (byte 3)."""

    COMMAND = 1
    STATUS = 2
    NACK = 3
    OBSERVATION = 4
    SUBSCRIBE = 5


class Flag(IntEnum):
    """Bits of a command's flags byte."""

    STOP = 1  # stop at once (no ramp)
    HELLO = 2  # a handshake: answer with a status, move nothing


class StatusFlag(IntEnum):
    """Bits of a status's flags byte."""

    WATCHDOG = 1  # stopped by the watchdog (no valid command within the lifetime)
    ODOMETRY = 2  # the odometry fields hold wheel odometry
    BATTERY = 4  # the battery field holds a reading
    CLIPPED = 8  # the last command was clipped to the robot's limits


class Reject(IntEnum):
    """What the robot did with a packet; everything but ACCEPTED and HELLO is dropped."""

    ACCEPTED = 0
    HELLO = 1
    MALFORMED = 2
    FOREIGN = 3  # another robot's packet (a shared radio)
    UNAUTHENTICATED = 4
    SESSION = 5  # of another session (the robot rebooted, or a replay across a reboot)
    REPLAYED = 6
    OUT_OF_ORDER = 7
    STALE = 8


#: The counters a robot keeps and reports, in their order on the wire.
COUNTER_NAMES = (
    "accepted",
    "malformed",
    "foreign",
    "unauthenticated",
    "session",
    "replayed",
    "out_of_order",
    "stale",
)
_REJECT_COUNTER = {
    Reject.ACCEPTED: "accepted",
    Reject.MALFORMED: "malformed",
    Reject.FOREIGN: "foreign",
    Reject.UNAUTHENTICATED: "unauthenticated",
    Reject.SESSION: "session",
    Reject.REPLAYED: "replayed",
    Reject.OUT_OF_ORDER: "out_of_order",
    Reject.STALE: "stale",
}

# magic, version, type, robot, flags, lifetime ms, seq, session, send time us, v, w
_COMMAND = struct.Struct("<2sBBBBHQIQff")
COMMAND_SIZE = _COMMAND.size + TAG  # 68
# magic, version, type, robot, flags, reserved, ack seq, session, robot time us,
# battery V, odometry x, y, theta, v, w, 8 counters
_STATUS = struct.Struct("<2sBBBBHQIQffffff8I")
STATUS_SIZE = _STATUS.size + TAG  # 116
# magic, version, type, robot, reason, reserved
_NACK = struct.Struct("<2sBBBBH")
NACK_SIZE = _NACK.size  # 8 (not signed: it says that a packet's signature was wrong)


def sign(key: bytes, body: bytes) -> bytes:
    """``body`` with its HMAC-SHA256 tag appended."""
    return body + hmac.new(key, body, hashlib.sha256).digest()


def _verify(key: bytes, packet: bytes) -> bool:
    body, tag = packet[:-TAG], packet[-TAG:]
    return hmac.compare_digest(hmac.new(key, body, hashlib.sha256).digest(), tag)


@dataclass(frozen=True)
class WireCommand:
    """A command as it travels: for robot ``robot``, valid for ``lifetime`` s after
    ``send_time_us`` (host clock, µs)."""

    robot: int
    seq: int
    session: int
    send_time_us: int
    v: float
    w: float
    lifetime: float = 0.3
    flags: int = 0


def encode_command(key: bytes, c: WireCommand) -> bytes:
    """The signed packet of a command (68 bytes)."""
    body = _COMMAND.pack(
        MAGIC,
        VERSION,
        Kind.COMMAND,
        c.robot,
        c.flags,
        round(c.lifetime * 1000),
        c.seq,
        c.session,
        c.send_time_us,
        c.v,
        c.w,
    )
    return sign(key, body)


def decode_command(packet: bytes) -> WireCommand | None:
    """The fields of a command packet of the right size, magic, version and type (None
    otherwise); the tag is not checked here."""
    if len(packet) != COMMAND_SIZE:
        return None
    magic, ver, kind, robot, flags, life, seq, session, t, v, w = _COMMAND.unpack_from(packet)
    if magic != MAGIC or ver != VERSION or kind != Kind.COMMAND:
        return None
    return WireCommand(robot, seq, session, t, v, w, life / 1000.0, flags)


@dataclass(frozen=True)
class Status:
    """What a robot reports after each command it accepts (and each hello); ``ack_seq``
    is the sequence number of the packet it answers."""

    robot: int
    ack_seq: int
    session: int
    robot_time_us: int
    battery: float
    odometry: tuple[float, float, float]
    v: float
    w: float
    flags: int
    counters: dict[str, int]

    @property
    def watchdog(self) -> bool:
        return bool(self.flags & StatusFlag.WATCHDOG)


def encode_status(key: bytes, s: Status) -> bytes:
    body = _STATUS.pack(
        MAGIC,
        VERSION,
        Kind.STATUS,
        s.robot,
        s.flags,
        0,
        s.ack_seq,
        s.session,
        s.robot_time_us,
        s.battery,
        *s.odometry,
        s.v,
        s.w,
        *(min(s.counters.get(n, 0), 0xFFFFFFFF) for n in COUNTER_NAMES),
    )
    return sign(key, body)


def decode_status(key: bytes, packet: bytes) -> Status | None:
    """A status packet signed with ``key`` (None for anything else)."""
    if len(packet) != STATUS_SIZE or not _verify(key, packet):
        return None
    f = _STATUS.unpack_from(packet)
    if f[0] != MAGIC or f[1] != VERSION or f[2] != Kind.STATUS:
        return None
    return Status(
        robot=f[3],
        flags=f[4],
        ack_seq=f[6],
        session=f[7],
        robot_time_us=f[8],
        battery=f[9],
        odometry=(f[10], f[11], f[12]),
        v=f[13],
        w=f[14],
        counters=dict(zip(COUNTER_NAMES, f[15:], strict=True)),
    )


def encode_nack(robot: int, reason: Reject) -> bytes:
    return _NACK.pack(MAGIC, VERSION, Kind.NACK, robot, reason, 0)


def decode_nack(packet: bytes) -> tuple[int, Reject] | None:
    """``(robot, reason)`` of a nack packet (None for anything else)."""
    if len(packet) != NACK_SIZE:
        return None
    magic, ver, kind, robot, reason, _ = _NACK.unpack(packet)
    if (
        magic != MAGIC
        or ver != VERSION
        or kind != Kind.NACK
        or reason not in Reject._value2member_map_
    ):
        return None
    return robot, Reject(reason)


# ------------------------------------------------------------------------- framing


def cobs_encode(data: bytes) -> bytes:
    """Consistent overhead byte stuffing: ``data`` with no zero byte, then the 0 delimiter."""
    out = bytearray()
    block = bytearray()
    for byte in data:
        if byte == 0:
            out.append(len(block) + 1)
            out += block
            block.clear()
        else:
            block.append(byte)
            if len(block) == 254:
                out.append(255)
                out += block
                block.clear()
    out.append(len(block) + 1)
    out += block
    out.append(0)
    return bytes(out)


def cobs_decode(frame: bytes) -> bytes | None:
    """The data of one COBS frame (without its 0 delimiter); None when it is not valid."""
    if not frame:
        return None
    out = bytearray()
    i, n = 0, len(frame)
    while i < n:
        code = frame[i]
        end = i + code
        if code == 0 or end > n or 0 in frame[i + 1 : end]:
            return None
        out += frame[i + 1 : end]
        i = end
        if code < 255 and i < n:
            out.append(0)
    return bytes(out)


class FrameReader:
    """Splits a byte stream into COBS frames (a frame longer than ``max_frame`` is dropped
    and counted in ``overruns``)."""

    def __init__(self, max_frame: int = 512) -> None:
        self.max_frame = max_frame
        self._buf = bytearray()
        self.overruns = 0
        self._skip = False

    def feed(self, data: bytes) -> list[bytes]:
        frames = []
        for byte in data:
            if byte == 0:
                if not self._skip and self._buf:
                    frames.append(bytes(self._buf))
                self._buf.clear()
                self._skip = False
            elif not self._skip:
                self._buf.append(byte)
                if len(self._buf) > self.max_frame:
                    self.overruns += 1
                    self._buf.clear()
                    self._skip = True
        return frames


# ------------------------------------------------------------------------------ keys


def load_key(key_file: str | Path | None = None, key_env: str | None = None) -> bytes:
    """The rig's key: hex text (at least 16 bytes) in ``key_file``, else in the
    environment variable ``key_env``; InputError naming the file or variable."""
    if key_file is not None:
        p = Path(key_file)
        try:
            text = p.read_text(encoding="ascii")
        except FileNotFoundError:
            raise InputError(f"key file {p}: not found") from None
        except (OSError, UnicodeDecodeError) as e:
            raise InputError(
                f"key file {p}: cannot be read ({getattr(e, 'strerror', e)})"
            ) from None
        where = f"key file {p}"
    elif key_env is not None:
        text = os.environ.get(key_env, "")
        if not text:
            raise InputError(f"key variable {key_env}: not set in the environment")
        where = f"key variable {key_env}"
    else:
        raise InputError("no key: give key_file or key_env in the rig config")
    try:
        key = bytes.fromhex(text.strip())
    except ValueError:
        raise InputError(
            f'{where}: not a hex string (make one with: python -c "import secrets; print(secrets.token_hex(32))")'
        ) from None
    if len(key) < 16:
        raise InputError(f"{where}: the key has {len(key)} bytes, at least 16 are needed")
    return key


# ---------------------------------------------------------------------- robot side


@dataclass(frozen=True)
class RobotLimits:
    """What a robot enforces whatever it is sent: the input box and the ramp."""

    v_max: float = 0.15  # m/s
    w_max: float = 0.4  # rad/s
    a_max: float = 1.0  # m/s^2
    alpha_max: float = 4.0  # rad/s^2


@dataclass
class Counters:
    """Packets a robot accepted and rejected, by kind."""

    values: dict[str, int] = field(default_factory=lambda: dict.fromkeys(COUNTER_NAMES, 0))

    def add(self, r: Reject) -> None:
        name = _REJECT_COUNTER.get(r)
        if name:
            self.values[name] += 1

    @property
    def rejected(self) -> int:
        return sum(v for k, v in self.values.items() if k != "accepted")


def _finite32(x: float) -> bool:
    return math.isfinite(x)


class RobotEndpoint:
    """The robot's side of the protocol and its watchdog (what the firmware does).

    :meth:`receive` judges one packet at robot time ``now_us`` and returns the verdict
    and the reply to send back (a status, a nack or nothing); :meth:`tick` advances the
    motors by ``dt`` s: towards the accepted command within the ramp, or to a stop when
    the command's lifetime ends within the step (a command is never applied beyond its
    lifetime).

    Parameters
    ----------
    robot : int
        This robot's id (1 or 2).
    key : bytes
        The rig's key.
    session : int
        This boot's nonce (random, non-zero).
    limits : RobotLimits
    """

    def __init__(self, robot: int, key: bytes, session: int, limits: RobotLimits = RobotLimits()):
        if not 0 < session < 2**32:
            raise ValueError(f"session must be a non-zero 32-bit number, got {session}")
        self.robot, self.key, self.session, self.limits = robot, key, session, limits
        self.counters = Counters()
        self.top: int | None = None  # newest accepted sequence number
        self.window = 0  # bit i: top - i accepted
        self.offset: int | None = None  # min filter of robot - host clock, µs
        self.last_accept_us = 0
        self.target = (0.0, 0.0)  # the accepted command, clipped
        self.out = (0.0, 0.0)  # what the motors run now
        self.deadline_us: int | None = None  # the last command's lifetime ends
        self.watchdog_stopped = False
        self.clipped = False
        self.odometry = (0.0, 0.0, 0.0)
        self.battery = float("nan")
        self.now_us = 0
        self._last_nack_us: int | None = None
        self._last_hello_us: int | None = None

    # -------------------------------------------------------------- packets

    def judge(self, packet: bytes, now_us: int) -> tuple[Reject, WireCommand | None]:
        """The verdict on one packet (no state changes but the replay window, the clock
        offset and the accepted command)."""
        c = decode_command(packet)
        if c is None:
            return Reject.MALFORMED, None
        if c.robot != self.robot:
            return Reject.FOREIGN, c
        if not _verify(self.key, packet):
            return Reject.UNAUTHENTICATED, c
        if (
            not (_finite32(c.v) and _finite32(c.w))
            or not 0 < c.lifetime <= MAX_LIFETIME
            or c.flags & ~(Flag.STOP | Flag.HELLO)
        ):
            return Reject.MALFORMED, c
        if c.flags & Flag.HELLO:
            return Reject.HELLO, c
        if c.session != self.session:
            return Reject.SESSION, c
        if self.top is not None and c.seq <= self.top:
            back = self.top - c.seq
            seen = back < WINDOW and (self.window >> back) & 1
            return (Reject.REPLAYED if seen else Reject.OUT_OF_ORDER), c
        # Staleness without a shared clock: d = robot clock - host clock at sending; its
        # minimum over accepted packets (allowed to creep up by DRIFT of the time between
        # them) is the link's base delay; a packet later than that by more than its
        # lifetime is stale.
        d = now_us - c.send_time_us
        offset = d
        if self.offset is not None:
            creep = (now_us - self.last_accept_us) // round(1 / DRIFT)
            offset = min(d, self.offset + creep)
        if d - offset > _lifetime_us(c):
            return Reject.STALE, c
        # accepted: the window, the offset and the command
        if self.top is None:
            self.window = 1
        else:
            shift = c.seq - self.top
            self.window = (
                ((self.window << shift) | 1) & ((1 << WINDOW) - 1) if shift < WINDOW else 1
            )
        self.top = c.seq
        self.offset = offset
        self.last_accept_us = now_us
        return Reject.ACCEPTED, c

    def receive(self, packet: bytes, now_us: int) -> tuple[Reject, bytes | None]:
        """Judge a packet, apply it when accepted; the verdict and the reply (if any)."""
        self.now_us = now_us
        verdict, c = self.judge(packet, now_us)
        self.counters.add(verdict)
        if verdict is Reject.ACCEPTED and c is not None:
            lim = self.limits
            v = min(max(c.v, -lim.v_max), lim.v_max)
            w = min(max(c.w, -lim.w_max), lim.w_max)
            self.clipped = (v, w) != (c.v, c.w)
            if c.flags & Flag.STOP:
                self.target = self.out = (0.0, 0.0)
            else:
                self.target = (v, w)
            self.deadline_us = now_us + _lifetime_us(c)
            self.watchdog_stopped = False
            return verdict, self.status_packet(now_us, c.seq)
        if verdict is Reject.HELLO:
            # A hello moves nothing; answered at most 20 times a second (a replayed
            # hello can make no flood).
            if self._last_hello_us is None or now_us - self._last_hello_us >= 50_000:
                self._last_hello_us = now_us
                return verdict, self.status_packet(now_us, c.seq)
            return verdict, None
        if verdict is Reject.UNAUTHENTICATED and c is not None:
            # Say so (unsigned, at most twice a second): the host's key is not ours.
            if self._last_nack_us is None or now_us - self._last_nack_us >= 500_000:
                self._last_nack_us = now_us
                return verdict, encode_nack(self.robot, verdict)
        return verdict, None

    def status_packet(self, now_us: int, ack_seq: int) -> bytes:
        """The signed status answering the packet of sequence number ``ack_seq``."""
        flags = (StatusFlag.WATCHDOG if self.watchdog_stopped else 0) | (
            StatusFlag.CLIPPED if self.clipped else 0
        )
        if math.isfinite(self.battery):
            flags |= StatusFlag.BATTERY
        if self.odometry != (0.0, 0.0, 0.0):
            flags |= StatusFlag.ODOMETRY
        return encode_status(
            self.key,
            Status(
                robot=self.robot,
                ack_seq=ack_seq,
                session=self.session,
                robot_time_us=now_us,
                battery=self.battery,
                odometry=self.odometry,
                v=self.out[0],
                w=self.out[1],
                flags=flags,
                counters=dict(self.counters.values),
            ),
        )

    # ---------------------------------------------------------------- motors

    def tick(self, now_us: int, dt: float) -> tuple[float, float]:
        """The motors' (v, w) for the step [now, now + dt]: a stop when the last
        command's lifetime ends within it (the watchdog), else the accepted command
        within the ramp."""
        self.now_us = now_us
        if self.deadline_us is None or now_us + round(dt * 1e6) > self.deadline_us:
            if self.deadline_us is not None and not self.watchdog_stopped:
                self.watchdog_stopped = True
            self.target = self.out = (0.0, 0.0)
            return self.out
        lim = self.limits
        v = _ramp(self.out[0], self.target[0], lim.a_max * dt)
        w = _ramp(self.out[1], self.target[1], lim.alpha_max * dt)
        self.out = (v, w)
        return self.out


def _lifetime_us(c: WireCommand) -> int:
    return round(c.lifetime * 1000) * 1000


def _ramp(x: float, target: float, step: float) -> float:
    return min(max(target, x - step), x + step)
