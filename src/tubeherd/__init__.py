"""tubeherd: two unicycle robots joined by a flexible tube envelop an object and
drag it into a receptacle under model predictive control.

The method is that of "Non-Prehensile Object Transport by Nonholonomic Robots
Connected by Linear Deformable Elements"; equation numbers in docstrings are
the paper's.

The names a researcher needs are here (imported on first use, so that
``import tubeherd`` stays light)::

    import tubeherd as th

    scenario = th.load_scenario("demo")              # a file, or a shipped scenario's name
    result = th.run_mission(scenario, out_dir=Path("out/demo"))
    print(result.summary["outcome"])
"""

import os
from importlib import import_module
from typing import Any

# The MPC's linear algebra is on small matrices (120 x 120), where a threaded BLAS
# only adds synchronisation: 10x slower solves were measured with two processes
# on two cores. Takes effect when tubeherd is imported before numpy; an explicit
# setting of the variable wins.
for _name in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_name, "1")

__version__ = "0.2.0"

#: Public name -> the module that defines it.
_EXPORTS = {
    # the loop's types and protocols
    "Observation": "tubeherd.core",
    "Command": "tubeherd.core",
    "CommandLimits": "tubeherd.core",
    "GroundTruth": "tubeherd.core",
    "Rect": "tubeherd.core",
    "PlantFault": "tubeherd.core",
    "Stage": "tubeherd.core",
    "Plant": "tubeherd.core",
    "Perception": "tubeherd.core",
    "IdealPerception": "tubeherd.core",
    "StageController": "tubeherd.core",
    "InputError": "tubeherd.errors",
    "ScenarioError": "tubeherd.errors",
    # scenarios
    "Scenario": "tubeherd.scenario",
    "ControllerSettings": "tubeherd.scenario",
    "load_scenario": "tubeherd.scenario",
    "parse_scenario": "tubeherd.scenario",
    "apply_overrides": "tubeherd.scenario",
    "packaged_scenarios": "tubeherd.scenario",
    # plants
    "World": "tubeherd.plants.sim",
    "SimulationDiverged": "tubeherd.plants.sim",
    "make_plant": "tubeherd.plants",
    "check_plant": "tubeherd.plants",
    "PlantWrapper": "tubeherd.plants",
    "ObservationWrapper": "tubeherd.plants",
    "ObservationNoise": "tubeherd.plants",
    "MarkerDropout": "tubeherd.plants",
    "Latency": "tubeherd.plants",
    "CommandClip": "tubeherd.plants",
    "ActuationLag": "tubeherd.plants",
    "RigPlant": "tubeherd.plants.hardware",
    "RobotLink": "tubeherd.plants.hardware",
    "UdpLink": "tubeherd.plants.hardware",
    "SerialLink": "tubeherd.plants.hardware",
    "RobotEndpoint": "tubeherd.plants.hardware",
    "load_rig": "tubeherd.plants.hardware",
    "run_live": "tubeherd.plants.hardware",
    # the top-view camera (the extra tubeherd[camera])
    "CameraModel": "tubeherd.perception.camera",
    "Frame": "tubeherd.perception.camera",
    "CameraPlant": "tubeherd.perception.render",
    "SceneRenderer": "tubeherd.perception.render",
    "Detector": "tubeherd.perception.detect",
    "CameraPerception": "tubeherd.perception.track",
    "load_calibration": "tubeherd.perception.calibrate",
    "make_sensor": "tubeherd.perception",
    # avoidance
    "AvoidanceMethod": "tubeherd.avoidance",
    "register_avoidance": "tubeherd.avoidance",
    # control
    "EnvelopingProblem": "tubeherd.control",
    "TransportProblem": "tubeherd.control",
    "EnvelopingController": "tubeherd.control",
    "TransportController": "tubeherd.control",
    "MPCController": "tubeherd.control",
    "MPCResult": "tubeherd.control",
    "SolverStats": "tubeherd.control",
    "StepRecord": "tubeherd.control",
    "default_stages": "tubeherd.control",
    "register_stage": "tubeherd.control",
    # the loop and its outputs
    "run_mission": "tubeherd.runner",
    "read_log": "tubeherd.runner",
    "MissionResult": "tubeherd.runner",
    "make_figures": "tubeherd.viz.report",
}

__all__ = sorted(_EXPORTS) + ["__version__"]


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'tubeherd' has no attribute {name!r}")
    value = getattr(import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return __all__
