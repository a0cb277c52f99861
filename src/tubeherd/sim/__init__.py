"""The simulated world (MuJoCo)."""

from tubeherd.sim.world import PAIRS, GroundTruth, SimulationDiverged, World

__all__ = ["PAIRS", "GroundTruth", "SimulationDiverged", "World"]
