"""OpenCV, the camera's one optional dependency (the extra ``tubeherd[camera]``)."""

from __future__ import annotations

import importlib
from types import ModuleType

from tubeherd.errors import InputError

__all__ = ["require_cv2"]


def require_cv2() -> ModuleType:
    """OpenCV (4.7 or newer: the ArUco classes), or InputError with the install hint."""
    try:
        cv2 = importlib.import_module("cv2")
    except ImportError:
        raise InputError(
            "the camera needs OpenCV: pip install 'tubeherd[camera]' (opencv-python-headless)"
        ) from None
    if not hasattr(getattr(cv2, "aruco", None), "ArucoDetector"):
        raise InputError(
            f"the camera needs OpenCV 4.7 or newer (cv2.aruco.ArucoDetector); found "
            f"{cv2.__version__}: pip install 'tubeherd[camera]'"
        )
    return cv2
