"""The top-view camera: images in, observations out.

* :mod:`.camera`: the pinhole camera with OpenCV's lens distortion, mounted above the
  arena (:class:`CameraModel`), and the frames it gives (:class:`Frame`);
* :mod:`.rig`: the tags and colours of the rig (ArUco tags on the robots and at the
  arena's corners, red beads on the tube, the ChArUco calibration board);
* :mod:`.render`: frames rendered from the simulated state with MuJoCo's offscreen
  renderer, and what a real camera adds (lighting, glare, blur, noise, JPEG);
  :class:`CameraPlant` is a plant whose sensor is that camera;
* :mod:`.calibrate`: intrinsics and distortion from ChArUco views, the floor's pose
  from the corner tags, the calibration YAML;
* :mod:`.detect`: robots from their tags, beads by colour and connected components
  ordered from robot 1 to robot 2, the objects' outlines, mapped to the floor;
* :mod:`.track`: gating and constant-velocity filters; :class:`CameraPerception`, the
  :class:`~tubeherd.core.Perception` of frames.

OpenCV is the extra ``tubeherd[camera]``: :func:`require_cv2` says how to install it.
:data:`SENSORS` maps ``--perception`` names to ``factory(scenario) -> (plant, perception)``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from tubeherd.errors import InputError
from tubeherd.perception.opencv import require_cv2

__all__ = ["SENSORS", "make_sensor", "register_sensor", "require_cv2"]


def _ideal(scenario: Any) -> tuple[Any, Any]:
    from tubeherd.core import IdealPerception
    from tubeherd.plants import make_plant

    return make_plant(scenario), IdealPerception()


def _camera(scenario: Any) -> tuple[Any, Any]:
    from tubeherd.perception.track import camera_sensor

    return camera_sensor(scenario)


#: ``--perception`` choices: a factory of a plant and the perception of its sensor.
SENSORS: dict[str, Callable[[Any], tuple[Any, Any]]] = {"ideal": _ideal, "camera": _camera}


def register_sensor(name: str, factory: Callable[[Any], tuple[Any, Any]]) -> None:
    """Add a sensor factory ``factory(scenario) -> (plant, perception)`` under ``name``."""
    SENSORS[name] = factory


def make_sensor(name: str, scenario: Any) -> tuple[Any, Any]:
    """The plant and perception of sensor ``name`` for ``scenario``."""
    try:
        factory = SENSORS[name]
    except KeyError:
        raise InputError(
            f"unknown perception {name!r} (choose from {', '.join(SENSORS)})"
        ) from None
    return factory(scenario)
