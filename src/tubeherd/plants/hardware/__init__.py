"""Real robots: the robot link's protocol and links (UDP, serial), the rig's plant paced
by the wall clock, the rig config, and the ``tubeherd robot-sim`` stand-in.

Nothing here imports pyserial until a serial link is made (``tubeherd[robots]``).
"""

from __future__ import annotations

from tubeherd.plants.hardware.config import RigConfig, load_rig, parse_rig
from tubeherd.plants.hardware.links import PacketLink, RobotLink, SerialLink, UdpLink
from tubeherd.plants.hardware.live import make_rig_plant, run_live
from tubeherd.plants.hardware.protocol import RobotEndpoint, RobotLimits, load_key
from tubeherd.plants.hardware.rig import PlanAhead, RigPlant

__all__ = [
    "PacketLink",
    "PlanAhead",
    "RigConfig",
    "RigPlant",
    "RobotEndpoint",
    "RobotLimits",
    "RobotLink",
    "SerialLink",
    "UdpLink",
    "load_key",
    "load_rig",
    "make_rig_plant",
    "parse_rig",
    "run_live",
]
