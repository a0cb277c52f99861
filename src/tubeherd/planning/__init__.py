"""Global routes over the arena for the system's footprint: a clearance map of the
arena and shortest routes on it (:mod:`.grid`)."""

from tubeherd.planning.grid import ClearanceMap, Route

__all__ = ["ClearanceMap", "Route"]
