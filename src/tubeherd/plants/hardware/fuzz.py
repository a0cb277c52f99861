"""Hostile packets for a robot: what a test or ``tubeherd bench live`` throws at the
protocol's robot side to check that each is rejected, counted, and moves nothing.

Kinds (each with the verdict the robot must give): random bytes and truncated or
extended commands (malformed), bit flips of valid commands (unauthenticated, or
malformed or foreign where the flip hits the header), commands signed with another
key (unauthenticated), replays of captured commands (replayed within the window, out
of order below it), captured commands of an earlier session (session), and commands
signed with the right key but not valid (non-finite velocity, a lifetime of 0 or over
the maximum, unknown flags: malformed; what a host bug could send).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from tubeherd.plants.hardware.protocol import (
    COMMAND_SIZE,
    WINDOW,
    Reject,
    WireCommand,
    encode_command,
)

__all__ = ["KINDS", "fuzz_packets"]

KINDS = (
    "random",
    "truncated",
    "extended",
    "bitflip",
    "wrong_key",
    "replay_recent",
    "replay_old",
    "old_session",
    "signed_invalid",
)


def _flip_verdict(offset: int) -> Reject:
    if offset < 4:
        return Reject.MALFORMED  # magic, version, type
    if offset == 4:
        return Reject.FOREIGN  # the robot id (unless it flipped into ours: impossible, one bit)
    return Reject.UNAUTHENTICATED


def fuzz_packets(
    key: bytes,
    robot: int,
    captured: Sequence[bytes],
    old_session: Sequence[bytes],
    n: int,
    seed: int = 0,
) -> list[tuple[str, Reject, bytes]]:
    """``n`` hostile packets, each as ``(kind, expected verdict, packet)``.

    Parameters
    ----------
    key : bytes
        The rig's key (for the "signed_invalid" kind, which a host bug could send).
    robot : int
        The target robot's id.
    captured : sequence of bytes
        Commands the robot accepted, in order (at least ``WINDOW + 1``): the replays.
    old_session : sequence of bytes
        Valid commands of an earlier session of the robot.
    n : int
    seed : int
    """
    if len(captured) <= WINDOW or not old_session:
        raise ValueError(f"need more than {WINDOW} captured commands and one of an old session")
    rng = np.random.default_rng(seed)
    other_key = bytes(rng.integers(0, 256, 32, dtype=np.uint8))
    seq0 = int.from_bytes(captured[-1][8:16], "little")
    out: list[tuple[str, Reject, bytes]] = []
    for i in range(n):
        kind = KINDS[i % len(KINDS)]
        base = captured[int(rng.integers(len(captured)))]
        if kind == "random":
            size = int(rng.integers(0, 200))
            if size == COMMAND_SIZE:
                size += 1
            p, verdict = bytes(rng.integers(0, 256, size, dtype=np.uint8)), Reject.MALFORMED
        elif kind == "truncated":
            p, verdict = base[: int(rng.integers(0, COMMAND_SIZE))], Reject.MALFORMED
        elif kind == "extended":
            extra = bytes(rng.integers(0, 256, int(rng.integers(1, 64)), dtype=np.uint8))
            p, verdict = base + extra, Reject.MALFORMED
        elif kind == "bitflip":
            b = bytearray(base)
            bit = int(rng.integers(0, 8 * COMMAND_SIZE))
            b[bit // 8] ^= 1 << (bit % 8)
            p, verdict = bytes(b), _flip_verdict(bit // 8)
        elif kind == "wrong_key":
            c = _fields(base)
            c = WireCommand(**{**c.__dict__, "seq": seq0 + 1 + i, "v": float(rng.uniform(-1, 1))})
            p, verdict = encode_command(other_key, c), Reject.UNAUTHENTICATED
        elif kind == "replay_recent":
            p, verdict = captured[-1 - int(rng.integers(0, WINDOW))], Reject.REPLAYED
        elif kind == "replay_old":
            p = captured[int(rng.integers(0, len(captured) - WINDOW))]
            verdict = Reject.OUT_OF_ORDER
        elif kind == "old_session":
            c = _fields(old_session[int(rng.integers(len(old_session)))])
            c = WireCommand(**{**c.__dict__, "seq": seq0 + 1 + i})
            p, verdict = encode_command(key, c), Reject.SESSION
        else:  # signed_invalid
            c = _fields(base)
            which = i // len(KINDS) % 4
            bad = {
                0: {"v": float("nan")},
                1: {"w": float("inf")},
                2: {"lifetime": 0.0},
                3: {"flags": 0x80},
            }[which]
            c = WireCommand(**{**c.__dict__, "seq": seq0 + 1 + i, **bad})
            p, verdict = encode_command(key, c), Reject.MALFORMED
        out.append((kind, verdict, p))
    return out


def _fields(packet: bytes) -> WireCommand:
    from tubeherd.plants.hardware.protocol import decode_command

    c = decode_command(packet)
    assert c is not None
    return c
