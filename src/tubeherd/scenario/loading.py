"""Reading scenario (and suite) files: bounded, strict YAML, then the schema, then the
geometry.

Every problem becomes a :class:`~tubeherd.errors.ScenarioError` whose messages name
the key, the value (shortened) and the rule. The reader refuses, before parsing
anything: files over :data:`MAX_BYTES`, text that is not UTF-8; and while parsing:
duplicate keys, nesting deeper than :data:`MAX_DEPTH`, and aliases that would expand
the document beyond :data:`MAX_NODES` nodes (a "billion laughs" file), so that no
input can hang or exhaust the machine.
"""

from __future__ import annotations

import copy
import reprlib
from collections.abc import Sequence
from importlib import resources
from importlib.resources.abc import Traversable
from pathlib import Path
from typing import Any

import yaml
from pydantic import ValidationError

from tubeherd.errors import ScenarioError
from tubeherd.scenario.checks import check_geometry
from tubeherd.scenario.schema import SCHEMA_VERSION, Scenario

__all__ = [
    "MAX_BYTES",
    "MAX_DEPTH",
    "MAX_NODES",
    "apply_overrides",
    "load_scenario",
    "packaged_scenarios",
    "parse_scenario",
    "read_yaml",
    "resolve_scenario",
    "shorten",
]

#: Largest scenario or suite file read, bytes.
MAX_BYTES = 1_000_000
#: Deepest nesting of mappings and lists.
MAX_DEPTH = 50
#: Most nodes of a document once its aliases are expanded.
MAX_NODES = 200_000

_repr = reprlib.Repr()
_repr.maxstring = 60
_repr.maxother = 60
_repr.maxlist = _repr.maxtuple = 6
_repr.maxdict = 4
_repr.maxlevel = 2


def shorten(value: Any) -> str:
    """A repr of ``value`` of bounded length, for messages."""
    text = _repr.repr(value)
    return text if len(text) <= 120 else text[:117] + "..."


class _Loader(yaml.SafeLoader):
    """SafeLoader that refuses duplicate keys, deep nesting and alias bombs."""

    def __init__(self, stream: str) -> None:
        super().__init__(stream)
        self._depth = 0

    def compose_node(self, parent, index):  # noqa: ANN001, ANN201
        self._depth += 1
        try:
            if self._depth > MAX_DEPTH:
                mark = self.peek_event().start_mark
                raise yaml.YAMLError(
                    f"nested deeper than {MAX_DEPTH} levels (line {mark.line + 1})"
                )
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1

    def construct_mapping(self, node, deep=False):  # noqa: ANN001, ANN201
        if isinstance(node, yaml.MappingNode):
            seen: dict[Any, int] = {}
            for key_node, _ in node.value:
                if isinstance(key_node, yaml.ScalarNode):
                    key = self.construct_object(key_node)
                    if key in seen:
                        raise yaml.YAMLError(
                            f"duplicate key {shorten(key)} (lines {seen[key] + 1} and "
                            f"{key_node.start_mark.line + 1})"
                        )
                    seen[key] = key_node.start_mark.line
        return super().construct_mapping(node, deep)


def _expanded_size(node: yaml.Node, memo: dict[int, int]) -> int:
    """Nodes of ``node`` with every alias expanded (shared subtrees counted each time)."""
    key = id(node)
    if key in memo:
        return memo[key]
    memo[key] = MAX_NODES + 1  # a cycle (a recursive alias) counts as too large
    n = 1
    if isinstance(node, yaml.SequenceNode):
        n += sum(_expanded_size(v, memo) for v in node.value)
    elif isinstance(node, yaml.MappingNode):
        n += sum(_expanded_size(k, memo) + _expanded_size(v, memo) for k, v in node.value)
    memo[key] = min(n, MAX_NODES + 1)
    return memo[key]


def load_yaml_text(text: str, source: str) -> Any:
    """Parse YAML text with the limits of this module; ScenarioError on any problem."""
    loader = None
    try:
        loader = _Loader(text)
        node = loader.get_single_node()
        if node is None:
            return None
        if _expanded_size(node, {}) > MAX_NODES:
            raise yaml.YAMLError(f"aliases expand the document beyond {MAX_NODES} nodes (refused)")
        return loader.construct_document(node)
    except yaml.YAMLError as e:
        raise ScenarioError([f"not valid YAML: {_one_line(e)}"], source) from None
    except RecursionError:
        raise ScenarioError([f"nested deeper than {MAX_DEPTH} levels"], source) from None
    finally:
        if loader is not None:
            loader.dispose()


def _one_line(e: Exception) -> str:
    return " ".join(str(e).split())[:300]


def read_yaml(path: str | Path) -> Any:
    """The YAML document of a file, within the limits of this module."""
    p = Path(path)
    source = str(p)
    try:
        if p.is_dir():
            raise ScenarioError(["is a folder, not a file"], source)
        size = p.stat().st_size
        if size > MAX_BYTES:
            raise ScenarioError(
                [f"the file has {size} bytes, over the limit of {MAX_BYTES} (refused)"], source
            )
        raw = p.read_bytes()
    except OSError as e:
        raise ScenarioError([f"cannot read the file ({e.strerror})"], source) from None
    if len(raw) > MAX_BYTES:  # grew since stat, or a special file
        raise ScenarioError([f"the file is over the limit of {MAX_BYTES} bytes"], source)
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        raise ScenarioError(
            [f"not UTF-8 text (byte 0x{raw[e.start]:02x} at offset {e.start})"], source
        ) from None
    return load_yaml_text(text, source)


# ----------------------------------------------------------------------- the schema

_UNION_TAGS = {"box", "cubes", "polyline"}


def _key_path(loc: Sequence[Any]) -> list[Any]:
    """A pydantic error location without the obstacle union's tag (``obstacles.0.box.size``
    is the key ``obstacles.0.size``)."""
    out: list[Any] = []
    for i, part in enumerate(loc):
        tagged = i >= 2 and loc[i - 2] == "obstacles" and isinstance(loc[i - 1], int)
        if not (tagged and part in _UNION_TAGS):
            out.append(part)
    return out


def _at(data: Any, loc: Sequence[Any]) -> Any:
    """The value at a key path in the input (None if not there)."""
    node = data
    for part in loc:
        try:
            node = node[part]
        except (KeyError, IndexError, TypeError):
            return None
    return node


def _format_error(err: dict[str, Any], data: Any) -> str:
    loc = _key_path(err["loc"])
    key = ".".join(str(p) for p in loc)
    if err["type"] == "extra_forbidden":
        return f"{key}: unknown key"
    if err["type"] == "missing":
        if loc and isinstance(loc[-1], int):  # a tuple given too few values
            parent = _at(data, loc[:-1])
            pkey = ".".join(str(p) for p in loc[:-1])
            n = len(parent) if isinstance(parent, list | tuple) else "?"
            return (
                f"{pkey} = {shorten(parent)}: too few values (got {n}, needs more than {loc[-1]})"
            )
        return f"{key}: required key is missing"
    if err["type"] == "too_long" and "Tuple" in err["msg"]:
        return f"{key} = {shorten(err.get('input'))}: too many values ({err['msg']})"
    if err["type"] == "union_tag_invalid":  # pydantic's message repeats the tag in full
        ctx = err.get("ctx", {})
        tag = shorten(ctx.get("tag"))
        name = str(ctx.get("discriminator", "type")).strip("'")
        return f"{key}.{name} = {tag}: not one of {ctx.get('expected_tags')}"
    value = err.get("input")
    shown = "{...}" if isinstance(value, dict) else shorten(value)
    return f"{key} = {shown}: {err['msg']}"


def parse_scenario(data: Any, source: str = "scenario") -> Scenario:
    """Validate a scenario mapping (schema and geometry); raise ScenarioError."""
    if not isinstance(data, dict):
        raise ScenarioError(["the file must hold a mapping of keys"], source)
    version = data.get("schema_version")
    if version != SCHEMA_VERSION:
        raise ScenarioError(
            [
                f"schema_version = {shorten(version)}: this tubeherd reads schema_version "
                f"{SCHEMA_VERSION}"
            ],
            source,
        )
    try:
        sc = Scenario.model_validate(data)
    except ValidationError as e:
        problems = list(dict.fromkeys(_format_error(err, data) for err in e.errors()))
        raise ScenarioError(problems[:20], source) from None
    except RecursionError:
        raise ScenarioError([f"nested deeper than {MAX_DEPTH} levels"], source) from None
    problems = check_geometry(sc)
    if problems:
        raise ScenarioError(problems, source)
    return sc


def apply_overrides(
    data: dict[str, Any], overrides: Sequence[str], source: str = "--set"
) -> dict[str, Any]:
    """Apply ``key.sub=value`` overrides (value parsed as YAML) to a scenario mapping."""
    out = copy.deepcopy(data)
    for item in overrides:
        if "=" not in item:
            raise ScenarioError([f"{shorten(item)}: expected key=value"], source)
        key, raw = item.split("=", 1)
        if not key.strip():
            raise ScenarioError([f"{shorten(item)}: the key before '=' is empty"], source)
        parts = key.strip().split(".")
        node: Any = out
        for part in parts[:-1]:
            if isinstance(node, list) and part.isdigit() and int(part) < len(node):
                node = node[int(part)]
            elif isinstance(node, dict):
                node = node.setdefault(part, {})
            else:
                raise ScenarioError([f"{key}: no such key"], source)
        last = parts[-1]
        value = load_yaml_text(raw, f"{source} {key}") if raw.strip() else None
        if isinstance(node, list) and last.isdigit() and int(last) < len(node):
            node[int(last)] = value
        elif isinstance(node, dict):
            node[last] = value
        else:
            raise ScenarioError([f"{key}: no such key"], source)
    return out


# ------------------------------------------------------------------ shipped scenarios


def _data() -> Traversable:
    return resources.files("tubeherd") / "data"


def packaged_scenarios() -> dict[str, Traversable]:
    """The scenarios shipped with tubeherd, by name (``demo``, ``paper/fig8a``, ...)."""
    root = _data() / "scenarios"
    out: dict[str, Traversable] = {}

    def walk(node: Traversable, prefix: str) -> None:
        for child in sorted(node.iterdir(), key=lambda c: c.name):
            if child.is_dir():
                walk(child, f"{prefix}{child.name}/")
            elif child.name.endswith(".yaml"):
                out[prefix + child.name[: -len(".yaml")]] = child

    walk(root, "")
    return out


def resolve_scenario(name: str | Path) -> Path:
    """A scenario file: the path if it exists, else a shipped scenario by name
    (``demo``, ``paper/fig8a`` or just ``fig8a``)."""
    p = Path(name)
    if p.exists() or p.suffix in (".yaml", ".yml") or len(p.parts) > 2:
        return p
    shipped = packaged_scenarios()
    key = str(name)
    if key not in shipped:
        by_stem = [k for k in shipped if k.rsplit("/", 1)[-1] == key]
        if len(by_stem) != 1:
            raise ScenarioError(
                [
                    f"no such file, nor a shipped scenario of that name (shipped: "
                    f"{', '.join(shipped)})"
                ],
                key,
            )
        key = by_stem[0]
    with resources.as_file(shipped[key]) as path:
        return Path(path)


def load_scenario(path: str | Path, overrides: Sequence[str] = ()) -> Scenario:
    """Read, override and validate a scenario file (or a shipped scenario by name);
    raise ScenarioError on any problem."""
    p = resolve_scenario(path)
    data = read_yaml(p)
    if overrides:
        if not isinstance(data, dict):
            raise ScenarioError(["the file must hold a mapping of keys"], str(p))
        data = apply_overrides(data, overrides)
    return parse_scenario(data, str(path))
