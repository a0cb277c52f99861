"""Scenarios: the pydantic schema (every field described, with its unit), the geometric
checks, loading with ``--set`` overrides, and the scenarios shipped with tubeherd."""

from tubeherd.errors import ScenarioError
from tubeherd.scenario.checks import (
    check_geometry,
    object_polygon,
    obstacle_pieces,
    start_observation,
)
from tubeherd.scenario.loading import (
    apply_overrides,
    load_scenario,
    packaged_scenarios,
    parse_scenario,
    read_yaml,
    resolve_scenario,
)
from tubeherd.scenario.schema import (
    SCHEMA_VERSION,
    Arena,
    BoxObstacle,
    ControllerSettings,
    CubesObstacle,
    EnvelopingSettings,
    EstimatorSettings,
    ObjectSpec,
    PolylineObstacle,
    Receptacle,
    Robots,
    Scenario,
    Simulation,
    TransportSettings,
    Tube,
    json_schema,
)

__all__ = [
    "SCHEMA_VERSION",
    "Arena",
    "BoxObstacle",
    "ControllerSettings",
    "CubesObstacle",
    "EnvelopingSettings",
    "EstimatorSettings",
    "ObjectSpec",
    "PolylineObstacle",
    "Receptacle",
    "Robots",
    "Scenario",
    "ScenarioError",
    "Simulation",
    "TransportSettings",
    "Tube",
    "apply_overrides",
    "check_geometry",
    "json_schema",
    "load_scenario",
    "object_polygon",
    "obstacle_pieces",
    "packaged_scenarios",
    "parse_scenario",
    "read_yaml",
    "resolve_scenario",
    "start_observation",
]
