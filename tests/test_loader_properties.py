"""Property-based tests of the scenario loader (hypothesis): whatever the document, it
loads or is refused with short messages that name the key, never a traceback or a hang."""

from __future__ import annotations

import copy
import math
import subprocess
import sys

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tubeherd.errors import ScenarioError
from tubeherd.scenario import load_scenario, parse_scenario
from tubeherd.scenario.loading import MAX_BYTES, MAX_DEPTH, load_yaml_text

from .conftest import BASE

KEYS = [
    "schema_version",
    "name",
    "robots",
    "initial",
    "objects",
    "vertices",
    "pose",
    "mass",
    "obstacles",
    "type",
    "box",
    "center",
    "size",
    "receptacle",
    "controller",
    "horizon",
    "simulation",
    "time_limit",
    "tube",
    "markers",
    "arena",
    "width",
    "solver",
    "avoidance",
]
scalars = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(min_value=-(10**30), max_value=10**30),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([1e308, -1e308, 1e-320, 10**400]),
    st.text(max_size=20),
)
keys = st.one_of(st.sampled_from(KEYS), st.text(min_size=1, max_size=12))
documents = st.recursive(
    scalars,
    lambda inner: st.one_of(st.lists(inner, max_size=5), st.dictionaries(keys, inner, max_size=5)),
    max_leaves=30,
)
# Thousands of documents. No deadline: a timing bound fails on a loaded machine (it did
# with a sweep beside the suite); hostile documents are refused by counting (depth,
# alias expansion, size) before anything is built, which the assertions check.
FAST = settings(
    max_examples=1000,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)


def _outcome(doc_text: str) -> tuple[str, list[str]]:
    """("ok" | "refused", messages) of loading a YAML text as a scenario."""
    try:
        data = load_yaml_text(doc_text, "doc")
        parse_scenario(data, "doc")
    except ScenarioError as e:
        return "refused", e.problems
    return "ok", []


def _short(messages: list[str]) -> None:
    assert 1 <= len(messages) <= 20
    assert all(0 < len(m) <= 400 for m in messages), max(messages, key=len)


@pytest.mark.parametrize("tag", [10**400, "x" * 1000, "boxx"])
def test_an_unknown_obstacle_type_is_named_shortly(tag):
    """Found by the property below: pydantic's message repeats the union's tag in full."""
    doc = copy.deepcopy(BASE)
    doc["obstacles"] = [{"type": tag}]
    kind, messages = _outcome(_dump(doc))
    assert kind == "refused"
    _short(messages)
    (m,) = [m for m in messages if "obstacles.0.type" in m]
    assert m.endswith("not one of 'box', 'cubes', 'polyline'")


def _dump(doc) -> str:
    try:
        return yaml.safe_dump(doc)
    except (OverflowError, yaml.representer.RepresenterError):
        return yaml.safe_dump(str(doc))


@FAST
@given(documents)
def test_any_document_is_loaded_or_refused_with_short_messages(doc):
    kind, messages = _outcome(_dump(doc))
    if kind == "refused":
        _short(messages)


def _paths(node, prefix=()):
    """Every key path of a mapping/list tree."""
    if isinstance(node, dict):
        for k, v in node.items():
            yield (*prefix, k)
            yield from _paths(v, (*prefix, k))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            yield (*prefix, i)
            yield from _paths(v, (*prefix, i))


BASE_PATHS = list(_paths(BASE))


@FAST
@given(st.sampled_from(BASE_PATHS), documents)
def test_a_bad_value_anywhere_in_a_valid_scenario_is_named_by_its_key(path, value):
    doc = copy.deepcopy(BASE)
    node = doc
    for k in path[:-1]:
        node = node[k]
    node[path[-1]] = value
    kind, messages = _outcome(_dump(doc))
    if kind == "refused":
        _short(messages)
        top = str(path[0])
        # the message names the key that was changed (or its section, or the geometry it broke)
        assert any(top in m or "overlap" in m or "arena" in m or "robot" in m for m in messages), (
            path,
            messages,
        )


@FAST
@given(
    st.sampled_from(BASE_PATHS),
    st.one_of(
        st.sampled_from(["box", "cubes", "polyline", "zzz"]), st.text(max_size=8).map("x_".__add__)
    ),
    documents,
)
def test_an_unknown_key_is_named(path, key, value):
    doc = copy.deepcopy(BASE)
    node = doc
    for k in path:
        if not isinstance(node[k], dict):
            break
        node = node[k]
    if not isinstance(node, dict) or key in node:
        return
    node[key] = value
    kind, messages = _outcome(_dump(doc))
    assert kind == "refused"
    assert any(f"{key}: unknown key" in m for m in messages) or any(
        "schema_version" in m for m in messages
    ), messages


def _bomb(levels: int, width: int) -> str:
    lines = ["a0: &a0 [lol, lol]"]
    for i in range(1, levels):
        refs = ", ".join([f"*a{i - 1}"] * width)
        lines.append(f"a{i}: &a{i} [{refs}]")
    lines.append(f"obstacles: *a{levels - 1}")
    return "\n".join(lines) + "\n"


@settings(max_examples=50, deadline=None)
@given(st.integers(3, 40), st.integers(2, 12))
def test_alias_bombs_are_refused(levels, width):
    kind, messages = _outcome(_bomb(levels, width))
    # The innermost list holds 2 scalars (3 nodes), each level `width` copies of the one
    # below: the last alias alone expands to at least 3 * width**(levels - 1) nodes.
    if 3 * width ** (levels - 1) > 200_000:
        assert kind == "refused" and "aliases expand" in messages[0]
    _short(messages)


@settings(max_examples=30, deadline=None)
@given(st.integers(MAX_DEPTH + 1, 50_000), st.sampled_from(["[", "{a: "]))
def test_deep_nesting_is_refused(depth, opener):
    closer = "]" if opener == "[" else "}"
    kind, messages = _outcome(opener * depth + "1" + closer * depth)
    assert kind == "refused" and "nested deeper" in messages[0]


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=2000))
def test_random_bytes_are_refused_or_loaded(tmp_path_factory, raw):
    f = tmp_path_factory.mktemp("bytes") / "x.yaml"
    f.write_bytes(raw)
    try:
        load_scenario(f)
    except ScenarioError as e:
        _short(e.problems)


def _cli(tmp_path, content: bytes, *args: str) -> subprocess.CompletedProcess:
    f = tmp_path / "s.yaml"
    f.write_bytes(content)
    return subprocess.run(
        [sys.executable, "-m", "tubeherd.cli", *args, str(f)],
        capture_output=True,
        text=True,
        timeout=60,
    )


def test_the_review_findings_exit_2_with_one_line(tmp_path):
    """The inputs of the review: a billion-laughs file, Latin-1 and UTF-16 text, binary,
    20,000 levels of nesting, a file over the size limit, duplicate keys, a
    one-coordinate point; for validate and for run."""
    good = yaml.safe_dump(BASE)
    one_coordinate = copy.deepcopy(BASE)
    one_coordinate["receptacle"]["center"] = [0.15]
    cases = {
        "bomb": _bomb(9, 9).encode(),
        "latin1": ("name: caf\xe9\n" + good).encode("latin-1"),
        "utf16": good.encode("utf-16"),
        "binary": bytes(range(256)) * 4,
        "deep": b"[" * 20_000 + b"1" + b"]" * 20_000,
        "huge": b"name: x\nobjects: [" + b"1, " * (MAX_BYTES // 3) + b"1]\n",
        "duplicate": (good + "name: again\n").encode(),
        "point": yaml.safe_dump(one_coordinate).encode(),
    }
    expect = {
        "bomb": "aliases expand",
        "latin1": "not UTF-8",
        "utf16": "not UTF-8",
        "binary": "not UTF-8",
        "deep": "nested deeper",
        "huge": "over the limit",
        "duplicate": "duplicate key 'name'",
        "point": "receptacle.center = [0.15]: too few values",
    }
    for name, content in cases.items():
        for command in (
            ["validate"],
            ["run", "--quiet", "--no-figures", "--out", str(tmp_path / "o")],
        ):
            p = _cli(tmp_path, content, *command)
            assert p.returncode == 2, (name, command, p.stderr[-500:])
            assert "Traceback" not in p.stderr and expect[name] in p.stderr, (name, p.stderr)
            assert len(p.stderr) < 2000, name
            assert not (tmp_path / "o").exists()


def test_nan_and_inf_are_refused_by_name():
    for value in (math.nan, math.inf, -math.inf):
        doc = copy.deepcopy(BASE)
        doc["objects"][0]["mass"] = value
        kind, messages = _outcome(_dump(doc))
        assert kind == "refused" and any(m.startswith("objects.0.mass") for m in messages)
