"""The simulated world (MuJoCo) and scripted drives."""

from tubeherd.plants.sim.world import PAIRS, GroundTruth, SimulationDiverged, World

__all__ = ["PAIRS", "GroundTruth", "SimulationDiverged", "World"]
