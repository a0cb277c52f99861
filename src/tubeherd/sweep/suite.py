"""Suite files: which scenes a benchmark runs, checked by a pydantic schema like scenarios.

A suite either lists scenario files (or shipped scenario names) or asks the generator
(:mod:`.generator`) for a number of scenes per difficulty class, drawn from a seed;
both may be combined. The same suite file and seed give the same scenes.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from tubeherd.errors import ScenarioError
from tubeherd.scenario.loading import _format_error, read_yaml, shorten

__all__ = ["CLASSES", "ClassRanges", "Suite", "load_suite", "resolve_suite"]

Range = tuple[float, float]


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class ClassRanges(_Model):
    """The generator's ranges of one difficulty class (each drawn uniformly)."""

    arena_width: Range = Field((1.2, 2.4), description="arena width, [min, max] m")
    arena_height: Range = Field((0.7, 1.4), description="arena height, [min, max] m")
    receptacle_size: Range = Field((0.22, 0.32), description="receptacle side, [min, max] m")
    object_radius: Range = Field(
        (0.025, 0.048),
        description="minimum enclosing radius r_t of the object, [min, max] m (the size "
        "limit (4) of the default tube is 0.054 m)",
    )
    object_mass: Range = Field((0.05, 0.4), description="object mass, [min, max] kg")
    object_friction: Range = Field((0.2, 0.6), description="object friction, [min, max] 1")
    non_convex: float = Field(0.5, ge=0, le=1, description="share of non-convex objects, 1")
    object_wall_gap: Range = Field(
        (0.15, 0.6), description="gap from the object to the nearest wall, [min, max] m"
    )
    near_wall: float = Field(
        0.0,
        ge=0,
        le=1,
        description="share of objects placed near a wall instead (gap 0.04-0.10 m, half of "
        "them in a corner), 1",
    )
    start_distance: Range = Field(
        (0.3, 0.8), description="robots' midpoint to the object at the start, [min, max] m"
    )
    robot_distance: Range = Field((0.14, 0.25), description="robots' start distance, [min, max] m")
    obstacles: tuple[int, int] = Field((0, 0), description="obstacles, [min, max] count")
    across: float = Field(
        0.0,
        ge=0,
        le=1,
        description="share of obstacles placed across the straight way (robots -> object -> "
        "receptacle) rather than beside it, 1",
    )
    narrow: float = Field(
        0.0,
        ge=0,
        le=1,
        description="chance of a narrow passage: two obstacles across the way with a gap of "
        "0.28-0.40 m between them, 1",
    )


#: The difficulty classes, each a set of generator ranges (documented in the README).
CLASSES: dict[str, ClassRanges] = {
    # no obstacles; the object away from the walls
    "easy": ClassRanges(),
    # obstacles beside the way; the object at least 10 cm from the walls
    "medium": ClassRanges(obstacles=(1, 4), object_wall_gap=(0.10, 0.5)),
    # obstacles across the way, narrow passages, objects near walls and in corners
    "hard": ClassRanges(
        obstacles=(2, 6), across=0.6, narrow=0.4, near_wall=0.5, object_wall_gap=(0.06, 0.4)
    ),
}


class Suite(_Model):
    """A benchmark suite."""

    schema_version: Literal[1] = Field(description="version of this schema")
    name: str = Field(description="the suite's name")
    description: str = Field("", description="what the suite measures")
    seed: Annotated[int, Field(ge=0, le=2**31)] = Field(0, description="the generator's seed")
    classes: dict[Literal["easy", "medium", "hard"], Annotated[int, Field(ge=0, le=10_000)]] = (
        Field({}, description="generated scenes per difficulty class, count")
    )
    scenarios: list[str] = Field(
        [], max_length=10_000, description="scenario files (relative to the suite) or shipped names"
    )
    time_limit: Annotated[float, Field(gt=0, le=3600)] = Field(
        300.0, description="simulated time limit of every run, s"
    )
    overrides: list[str] = Field(
        [], description="--set overrides applied to every scene (key=value)"
    )
    ranges: dict[Literal["easy", "medium", "hard"], ClassRanges] = Field(
        {}, description="the generator ranges of a class, replacing its defaults"
    )
    footprint_radius: Annotated[float, Field(gt=0, le=1)] = Field(
        0.10,
        description="radius of the disc that stands for the system in the route check, m "
        "(half of d_min + 2 r_e)",
    )

    @model_validator(mode="after")
    def _some(self) -> Suite:
        if not self.scenarios and not sum(self.classes.values()):
            raise ValueError("the suite holds no scene: give scenarios or classes")
        return self

    def class_ranges(self, name: str) -> ClassRanges:
        return self.ranges.get(name, CLASSES[name])


def resolve_suite(path: str | Path) -> Path:
    """A suite file: the path if it exists, else a shipped suite by name (``smoke``)."""
    p = Path(path)
    if p.exists() or p.suffix in (".yaml", ".yml"):
        return p
    from importlib import resources

    shipped = resources.files("tubeherd") / "data" / "suites" / f"{path}.yaml"
    if not shipped.is_file():
        raise ScenarioError(["no such file, nor a shipped suite of that name"], str(path))
    with resources.as_file(shipped) as f:
        return Path(f)


def load_suite(path: str | Path) -> Suite:
    """Read and validate a suite file; ScenarioError naming the key on any problem."""
    p = resolve_suite(path)
    data = read_yaml(p)
    if not isinstance(data, dict):
        raise ScenarioError(["the file must hold a mapping of keys"], str(p))
    if data.get("schema_version") != 1:
        raise ScenarioError(
            [f"schema_version = {shorten(data.get('schema_version'))}: this tubeherd reads 1"],
            str(p),
        )
    try:
        suite = Suite.model_validate(data)
    except ValidationError as e:
        raise ScenarioError(
            list(dict.fromkeys(_format_error(err, data) for err in e.errors()))[:20], str(p)
        ) from None
    return suite.model_copy(update={"scenarios": [_relative(s, p) for s in suite.scenarios]})


def _relative(name: str, suite_path: Path) -> str:
    """A scenario entry as a path relative to the suite file, when it is one."""
    q = Path(name)
    if q.suffix in (".yaml", ".yml") and not q.is_absolute():
        return str((suite_path.parent / q).resolve())
    return name
