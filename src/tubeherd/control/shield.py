"""A safety filter on the robots' commands: no robot drives its own rim into an
obstacle, and one dragged to within the margin of a wall or an obstacle backs off it.

The MPC keeps the robots off the obstacles through the soft bump (20) of the
max-margin distance, and an iterate stopped at the iteration limit, or a plan followed
after a failed solve, can still drive a robot into an obstacle. Before each command is
sent, each robot's way under it is predicted by (1): over the control period, its
speed going from the previous command's to the new one no faster than
``deceleration`` allows when it slows, then the way it needs to stop at that
deceleration (in the simulation, 5.2 mm from 0.15 m/s: 2.16 m/s^2). When that way
brings the robot's rim closer than ``margin`` to an obstacle, and closer than it is
now, its speed v is cut to the largest share (of ``SHARES``) that does not, its turn
rate w kept. Turning in place never moves a round robot, so a share always exists
when the robot is not running on from the previous command. A robot already within the
margin that stands (the tube's pull drags a stopped robot at a few mm/s) or whose
command closes the gap backs off at ``BACK_OFF``, forward or back, whichever opens it
more.

The walls are left to the MPC's bounds (7d) and (22c), which keep the robots'
centres ``controller.wall_margin`` inside them at every step of the plan, but for the
back-off: a robot within the margin of a wall that stands or closes in backs off it
too (the tube's pull drags a stopped robot, and the bounds do not hold it).

A robot the tube dragged beyond its bound (22c) makes the MPC's problem infeasible: at
stage 1 it must be back inside, and a robot heading along the wall cannot get there
in one period. Its solves fail, the robots stand, and the tube drags it further
(four transports of the standard suite stood so for 240-275 s). Where the MPC gives
no plan, :func:`unpin` takes each such robot back inside: it turns toward the
inside, forward or back, and drives off the wall as it comes round.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence

import numpy as np

from tubeherd.core import Rect
from tubeherd.planning.grid import clearance, distance_to_convex

__all__ = ["BACK_OFF", "SHARES", "UNPIN_MARGIN", "shield", "unpin", "way"]

#: The shares of a robot's commanded speed tried, largest first.
SHARES = (1.0, 0.5, 0.25, 0.0)

#: The speed at which a robot within the margin backs off the obstacle or wall, m/s.
BACK_OFF = 0.02

#: How far inside its bound (22c) :func:`unpin` takes a robot, m.
UNPIN_MARGIN = 0.005

#: Instants per control period at which a robot's predicted way is tested.
SAMPLES = 6


def way(
    pose: np.ndarray, v0: float, v: float, w: float, dt: float, deceleration: float
) -> np.ndarray:
    """The robot's positions (k, 2) under (1) over one period of the input [v, w], its
    speed starting from ``v0`` (slowing at ``deceleration`` at most), then until it
    has stopped at ``deceleration``."""
    x, y, heading = (float(c) for c in pose)
    h = dt / SAMPLES
    points, speed = [], float(v0)
    for k in itertools.count():
        period = k < SAMPLES  # the command's period, then the stop
        if period:
            target = v
        elif speed == 0.0:
            break
        else:
            target = 0.0  # then the stop
        if abs(target) < abs(speed) or target * speed < 0:  # slowing (or reversing)
            dv = min(deceleration * h, abs(speed - target))
            before, speed = speed, speed - np.sign(speed - target) * dv
            ramp = dv / deceleration  # the speed is linear in time until it is reached
            ds = 0.5 * (before + speed) * ramp + speed * (h - ramp)
        else:
            speed = target  # speeding up is taken as at once: the longer way
            ds = speed * h
        heading += w * h if period else 0.0
        x, y = x + ds * np.cos(heading), y + ds * np.sin(heading)
        points.append((x, y))
    return np.array(points)


def shield(
    robots: np.ndarray,
    u: np.ndarray,
    previous: np.ndarray,
    obstacles: Sequence[np.ndarray],
    radius: float,
    margin: float,
    dt: float,
    deceleration: float,
    arena: Rect | None = None,
) -> tuple[np.ndarray, list[tuple[int, float | None]]]:
    """The command ``u`` = [v1, w1, v2, w2] for the robots at ``robots`` (2, 3), sent
    after ``previous`` (the last command, [v1, w1, v2, w2]), each robot's v cut as the
    module says (the back-off also from the walls of ``arena``); and the (robot index,
    share) of those cut (share None: backing off)."""
    out = np.array(u, dtype=float).reshape(4)
    pieces = [np.asarray(p, dtype=float) for p in obstacles]
    if not pieces and arena is None:
        return out, []

    def rim(points: np.ndarray) -> float:
        if not pieces:
            return np.inf
        return min(float(distance_to_convex(points, p).min()) for p in pieces) - radius

    def near(points: np.ndarray) -> float:
        """The rim's clearance from the obstacles and the walls."""
        if arena is None:
            return rim(points)
        return min(rim(points), float(clearance(points, arena, ()).min()) - radius)

    cut: list[tuple[int, float | None]] = []
    for i, pose in enumerate(np.asarray(robots, dtype=float)):
        v, w, v0 = out[2 * i], out[2 * i + 1], float(previous[2 * i])
        gap = near(pose[None, :2])
        if gap < margin:
            # within the margin, standing (the tube may drag it) or closing the gap:
            # back off
            ways = {
                x: near(way(pose, v0, x, w, dt, deceleration)) for x in (v, BACK_OFF, -BACK_OFF)
            }
            best = max((BACK_OFF, -BACK_OFF), key=ways.__getitem__)
            closing = ways[v] < gap - 1e-9 or (v == 0.0 and v0 == 0.0)
            if closing and ways[best] > gap:
                out[2 * i] = best
                cut.append((i, None))
                continue
        if v == 0.0 and v0 == 0.0 or not pieces:
            continue
        now = rim(pose[None, :2])
        floor = min(margin, now) - 1e-9
        for share in SHARES:
            if rim(way(pose, v0, share * v, w, dt, deceleration)) >= floor:
                break
        if share * v != v:  # (a stop with the robot running on is no cut)
            out[2 * i] = share * v
            cut.append((i, share))
    return out, cut


def unpin(
    robots: np.ndarray,
    arena: Rect,
    radius: float,
    margin: float,
    v_max: float,
    w_max: float,
    dt: float,
) -> np.ndarray:
    """The command [v1, w1, v2, w2] that takes each robot at ``robots`` (2, 3) whose rim
    is within ``margin`` of a wall of ``arena`` (beyond its bound (22c)) back to
    ``margin + UNPIN_MARGIN``; zeros for the others.

    The way off is the sum n of the inward normals of the walls near it: those within
    the margin, and those a period's drive (v_max / 2) could bring it within the
    margin of (in a corner, driving off one wall must not drive onto the other). The
    robot turns toward n or -n, whichever is nearer its heading (it may back off), at
    w = e / dt within ``w_max`` for the heading error e, and drives at cos(e) times
    the speed that closes its deficit in one period (at most v_max / 2) once its way
    leads away from every near wall by at least 30 degrees: it never drives closer to
    one."""
    u = np.zeros(4)
    normals = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]])
    reach = margin + UNPIN_MARGIN + 0.5 * v_max * dt
    for i, (x, y, heading) in enumerate(np.asarray(robots, dtype=float)):
        rims = np.array([x - arena.xmin, arena.xmax - x, y - arena.ymin, arena.ymax - y]) - radius
        near = rims < reach
        n = normals[near].sum(axis=0)
        if not (rims < margin).any() or not n.any():
            continue
        deficit = float(margin + UNPIN_MARGIN - rims.min())
        e = float(np.angle(np.exp(1j * (np.arctan2(n[1], n[0]) - heading))))
        sign = 1.0
        if abs(e) > np.pi / 2:  # backing off is the nearer way
            e, sign = float(np.angle(np.exp(1j * (e - np.pi)))), -1.0
        u[2 * i + 1] = float(np.clip(e / dt, -w_max, w_max))
        way_off = sign * np.array([np.cos(heading), np.sin(heading)])
        if (normals[near] @ way_off).min() >= 0.5:
            u[2 * i] = sign * np.cos(e) * min(0.5 * v_max, deficit / dt)
    return u
