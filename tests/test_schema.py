"""The schema documents itself: every field described with its unit, the JSON Schema, and
the README's scenario reference generated from it."""

from __future__ import annotations

import json
import re
import typing
from pathlib import Path

from pydantic import BaseModel

from tubeherd.cli import main
from tubeherd.scenario import Scenario, json_schema
from tubeherd.scenario.docs import BEGIN, END, reference_markdown
from tubeherd.scenario.schema import BoxObstacle, CubesObstacle, ObjectSpec, PolylineObstacle

README = Path(__file__).resolve().parents[1] / "README.md"
#: The unit of a number's description comes after its last comma or in brackets.
UNIT = re.compile(
    r"(, |\[)(m|s|rad|px|kg|N|Pa|1|count|steps|m/s|rad/s|m\^2|1/m\^2|s\^2/m\^2|m and rad|\[m, rad\])\b"
)


def _fields(model: type[BaseModel], prefix: str = ""):
    for name, f in model.model_fields.items():
        ann = f.annotation
        if isinstance(ann, type) and issubclass(ann, BaseModel):
            yield from _fields(ann, f"{prefix}{name}.")
        else:
            yield f"{prefix}{name}", f


def _numeric(ann) -> bool:
    text = str(ann)
    return "float" in text or "int" in text


def test_every_field_has_a_description_and_every_number_a_unit():
    models = [(Scenario, ""), (ObjectSpec, "objects[]."), (BoxObstacle, "box.")]
    models += [(CubesObstacle, "cubes."), (PolylineObstacle, "polyline.")]
    missing, unitless = [], []
    for model, prefix in models:
        for key, f in _fields(model, prefix):
            if not f.description:
                missing.append(key)
            elif _numeric(f.annotation) and "Literal" not in str(f.annotation):
                if key != "schema_version" and not UNIT.search(f.description):
                    unitless.append(f"{key}: {f.description}")
    assert not missing, missing
    assert not unitless, unitless


def test_the_json_schema_offers_the_registered_choices(capsys):
    assert main(["schema"]) == 0
    schema = json.loads(capsys.readouterr().out)
    assert schema == json.loads(json.dumps(json_schema()))
    ctrl = schema["$defs"]["ControllerSettings"]["properties"]
    assert set(ctrl["avoidance"]["enum"]) >= {"maxmargin", "apf"}
    assert set(ctrl["solver"]["enum"]) == {"fatrop", "ipopt", "sqp", "rti"}
    assert schema["additionalProperties"] is False
    assert "unit" not in schema  # units are in the descriptions
    assert "m/s" in schema["$defs"]["Robots"]["properties"]["v_max"]["description"]


def test_the_readme_reference_is_the_generated_one():
    text = README.read_text()
    section = text.split(BEGIN, 1)[1].split(END, 1)[0]
    assert section.strip() == reference_markdown().strip()
    # and it lists every key of the schema
    for key, _ in _fields(Scenario):
        assert f"`{key}`" in section, key


def test_markdown_reference_from_the_command_line(capsys):
    assert main(["schema", "--markdown"]) == 0
    assert capsys.readouterr().out == reference_markdown()


def test_the_schema_types_name_their_bounds():
    md = reference_markdown()
    assert "| `controller.horizon` | int (>= 2, <= 200) | 30 |" in md
    assert "| `tube.markers` | int (>= 1, <= 31) | 3 |" in md
    assert typing.get_origin(Scenario.model_fields["obstacles"].annotation) is list
