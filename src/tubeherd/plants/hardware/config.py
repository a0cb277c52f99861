"""The rig configuration: one YAML file for a real rig (or its rehearsal against
``tubeherd robot-sim``): the mission's scenario, the key, the link to the robots and
their addresses or serial port, what the robots enforce, the camera and calibration,
and the live loop's timing. Frozen pydantic models, unknown keys rejected, every field
described with its unit; read with the bounded strict YAML reader of the scenarios.
"""

from __future__ import annotations

import ipaddress
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from tubeherd.errors import ScenarioError
from tubeherd.plants.hardware.protocol import MAX_LIFETIME, RobotLimits

__all__ = ["CAMERAS", "CameraSettings", "LiveSettings", "RigConfig", "load_rig", "parse_rig"]

RIG_SCHEMA_VERSION = 1
#: Observation sources by name; the camera issue's detector adds its own.
CAMERAS = ["robot-sim"]

Positive = Annotated[float, Field(gt=0, le=1e6, allow_inf_nan=False)]
Port = Annotated[int, Field(ge=1, le=65535)]


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


def _ipv4(host: str) -> str:
    try:
        ipaddress.IPv4Address(host)
    except ValueError:
        raise ValueError(f"must be an IPv4 address such as 192.168.4.11, got {host!r}") from None
    return host


class RobotAddress(_Model):
    """Where one robot listens (UDP)."""

    id: Literal[1, 2] = Field(
        description="the robot's id on the wire (1: robot 1 of the pair, 2: robot 2)"
    )
    host: str = Field(description="the robot's IPv4 address")
    port: Port = Field(9101, description="the robot's UDP port")

    _host = field_validator("host")(classmethod(lambda cls, v: _ipv4(v)))


class UdpLinkSettings(_Model):
    """Each robot at its own address (a WiFi module on the robot)."""

    kind: Literal["udp"] = Field(description="udp")
    robots: tuple[RobotAddress, RobotAddress] = Field(description="robot 1 and robot 2")

    @model_validator(mode="after")
    def _ids(self) -> UdpLinkSettings:
        if {r.id for r in self.robots} != {1, 2}:
            raise ValueError("the two robots need the ids 1 and 2")
        if len({(r.host, r.port) for r in self.robots}) != 2:
            raise ValueError("the two robots need different addresses")
        return self


class SerialLinkSettings(_Model):
    """Both robots behind one serial radio (a USB radio on the host, one on each robot)."""

    kind: Literal["serial"] = Field(description="serial")
    port: str = Field(description="the serial device (/dev/ttyUSB0) or a pyserial URL")
    baudrate: Annotated[int, Field(ge=1200, le=4_000_000)] = Field(115200, description="bit/s")


class RobotSettings(_Model):
    """What the robots enforce themselves (their firmware's constants; robot-sim takes
    them from here), and the host with them."""

    v_max: Positive = Field(0.15, description="|v| limit, m/s")
    w_max: Positive = Field(0.4, description="|w| limit, rad/s")
    a_max: Positive = Field(1.0, description="|dv/dt| limit, m/s^2")
    alpha_max: Positive = Field(4.0, description="|dw/dt| limit, rad/s^2")

    @property
    def limits(self) -> RobotLimits:
        return RobotLimits(self.v_max, self.w_max, self.a_max, self.alpha_max)


class CameraSettings(_Model):
    """The observation source: ``robot-sim`` is the stand-in's ideal camera stream."""

    kind: str = Field("robot-sim", description=f"the source ({', '.join(CAMERAS)})")
    host: str = Field("127.0.0.1", description="the stream's IPv4 address")
    port: Port = Field(9100, description="the stream's UDP port")
    calibration: str | None = Field(
        None, description="the camera's calibration file (a real camera), relative to this file"
    )
    max_age: Positive = Field(
        0.5, description="a frame older than this at a control tick stops the mission, s"
    )

    _host = field_validator("host")(classmethod(lambda cls, v: _ipv4(v)))

    @field_validator("kind")
    @classmethod
    def _kind(cls, v: str) -> str:
        if v not in CAMERAS:
            raise ValueError(f"unknown camera {v!r} (this tubeherd has: {', '.join(CAMERAS)})")
        return v


class LiveSettings(_Model):
    """The live loop's timing."""

    lifetime: Annotated[float, Field(gt=0, le=MAX_LIFETIME)] = Field(
        0.3, description="how long a robot runs a command without a newer one (its watchdog), s"
    )
    resend_interval: Positive = Field(
        0.075, description="the current command is sent again after this long without a send, s"
    )
    handshake_timeout: Positive = Field(
        2.0, description="how long the start waits for each robot's answer and the first frame, s"
    )
    silence_timeout: Positive = Field(
        1.0, description="a robot silent this long stops the mission, s"
    )
    send_deadline: Positive = Field(
        0.02,
        description="a period whose first command goes out later than this after its tick counts as missed, s",
    )

    @model_validator(mode="after")
    def _resend(self) -> LiveSettings:
        if self.resend_interval >= self.lifetime:
            raise ValueError(
                f"resend_interval {self.resend_interval} s must be below the lifetime {self.lifetime} s, "
                "or the robots stop between two sends"
            )
        return self


class RigConfig(_Model):
    """A rig: the mission, the key, the link, the robots, the camera, the timing."""

    schema_version: Literal[1] = Field(description="version of this schema")
    name: str = Field(description="the rig's name")
    scenario: str = Field(
        description="the mission: a scenario file (relative to this file) or a shipped scenario's name"
    )
    key_file: str | None = Field(
        None,
        description="a file holding the rig's key as hex (at least 16 bytes), relative to this file",
    )
    key_env: str | None = Field(
        None, description="or: the environment variable holding the key as hex"
    )
    link: Annotated[UdpLinkSettings | SerialLinkSettings, Field(discriminator="kind")] = Field(
        description="how the host reaches the robots"
    )
    robots: RobotSettings = Field(RobotSettings(), description="what the robots enforce")
    camera: CameraSettings = Field(CameraSettings(), description="the observation source")
    live: LiveSettings = Field(LiveSettings(), description="the live loop's timing")

    @model_validator(mode="after")
    def _one_key(self) -> RigConfig:
        if (self.key_file is None) == (self.key_env is None):
            raise ValueError("give exactly one of key_file and key_env")
        return self


def _resolve(base: Path, p: str) -> str:
    q = Path(p).expanduser()
    return str(q if q.is_absolute() else base / q)


def parse_rig(data: Any, source: str = "rig config", base: Path | None = None) -> RigConfig:
    """Validate a rig mapping; paths become relative to ``base``; ScenarioError naming the key."""
    from tubeherd.scenario.loading import _format_error

    if not isinstance(data, dict):
        raise ScenarioError(["the file must hold a mapping of keys"], source)
    try:
        cfg = RigConfig.model_validate(data)
    except ValidationError as e:
        errors = []
        for err in e.errors():
            loc = tuple(err["loc"])
            if loc[:1] == ("link",) and loc[1:2] in (("udp",), ("serial",)):
                err = {**err, "loc": loc[:1] + loc[2:]}  # the union's tag is not a key
            errors.append(err)
        problems = list(dict.fromkeys(_format_error(err, data) for err in errors))
        raise ScenarioError(problems[:20], source) from None
    if base is not None:
        upd: dict[str, Any] = {}
        if cfg.key_file:
            upd["key_file"] = _resolve(base, cfg.key_file)
        if (
            cfg.scenario.endswith((".yaml", ".yml"))
            or "/" in cfg.scenario
            and (base / cfg.scenario).exists()
        ):
            upd["scenario"] = _resolve(base, cfg.scenario)
        if cfg.camera.calibration:
            upd["camera"] = cfg.camera.model_copy(
                update={"calibration": _resolve(base, cfg.camera.calibration)}
            )
        cfg = cfg.model_copy(update=upd)
    return cfg


def load_rig(path: str | Path) -> RigConfig:
    """Read and validate a rig config file; ScenarioError (an InputError) on any problem."""
    from tubeherd.scenario.loading import read_yaml

    p = Path(path)
    if not p.exists():
        raise ScenarioError(["no such file"], str(p))
    return parse_rig(read_yaml(p), str(p), p.resolve().parent)
