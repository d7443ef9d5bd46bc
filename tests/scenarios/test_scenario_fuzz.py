"""Property-based fuzzing of scenario files: random mutations of the shipped TOML files (a value
changed to a random float, int, inf, nan, negative, huge, string, bool or list; a key deleted, added
or renamed). Every outcome is a `ScenarioError` naming the file and a field, or a valid spec whose
every numeric value lies inside its range in `FIELD_RANGES`; never another exception."""

import copy
import json
import math
from collections import Counter
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from scenarios.catalog import scenario_files
from scenarios.spec import FIELD_RANGES, ScenarioError, field_range, load_scenario, tomllib

BASES = {path: tomllib.loads(path.read_text()) for path in scenario_files()}
FILES_BY_SIMULATOR = {sim: sorted(p for p, d in BASES.items() if d["scenario"]["simulator"] == sim)
                      for sim in ("highway-env", "sumo")}
BOOLEAN_FIELDS = {"params.randomize_signal_offsets", "params.traffic_tactical_lane_changes"}
EXAMPLES_PER_SIMULATOR = 300
FUZZ_SETTINGS = settings(max_examples=EXAMPLES_PER_SIMULATOR, deadline=None, derandomize=True, database=None,
                         suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
TOML_INT_BITS = 63  # TOML integers are signed 64-bit
# Random strings: printable ASCII, so the TOML writer below needs no escapes beyond JSON's.
_TEXT = st.text(st.characters(min_codepoint=32, max_codepoint=126), max_size=12)


# -------------------------------------------------------------------------- TOML writing


def _toml_value(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return "nan" if math.isnan(value) else ("inf" if value > 0 else "-inf") if math.isinf(value) else repr(value)
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, list):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    return "{ " + ", ".join(f"{json.dumps(k)} = {_toml_value(v)}" for k, v in value.items()) + " }"


def to_toml(data: dict) -> str:
    """Top-level values first, then one [table] per top-level table, nested values inline."""
    lines = [f"{json.dumps(k)} = {_toml_value(v)}" for k, v in data.items() if not isinstance(v, dict)]
    for key, table in data.items():
        if isinstance(table, dict):
            lines.append(f"[{json.dumps(key)}]")
            lines += [f"{json.dumps(k)} = {_toml_value(v)}" for k, v in table.items()]
    return "\n".join(lines) + "\n"


# ------------------------------------------------------------------------------ mutations


def _paths(node, prefix=()):
    """The location of every value in the tree, as paths of keys and list indices."""
    items = node.items() if isinstance(node, dict) else enumerate(node) if isinstance(node, list) else ()
    for key, child in items:
        yield prefix + (key,)
        yield from _paths(child, prefix + (key,))


def _tables(node, prefix=()):
    """The paths of every table (dict) in the tree, the root's included."""
    if isinstance(node, dict):
        yield prefix
    items = node.items() if isinstance(node, dict) else enumerate(node) if isinstance(node, list) else ()
    for key, child in items:
        yield from _tables(child, prefix + (key,))


def _get(data, path):
    for key in path:
        data = data[key]
    return data


def _nearby(value):
    """Values around a numeric original: mostly in range, some just outside."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return st.nothing()
    if isinstance(value, int):
        return st.integers(-2, 3 * max(abs(value), 1))
    return st.floats(-0.1 * abs(value), 3.0 * max(abs(value), 1.0))


def _string_leaves(node):
    if isinstance(node, str):
        yield node
    for child in node.values() if isinstance(node, dict) else node if isinstance(node, list) else ():
        yield from _string_leaves(child)


# Every string of the shipped files (edge ids, lane words, layouts, ...): put in place of another
# string, they give routes broken only in how their edges connect, or valid ones.
KNOWN_STRINGS = sorted({s for data in BASES.values() for s in _string_leaves(data)})


def _new_values(original):
    return st.one_of(
        _nearby(original), _nearby(original),
        st.sampled_from(KNOWN_STRINGS) if isinstance(original, str) else st.nothing(),
        st.floats(allow_nan=True, allow_infinity=True),
        st.sampled_from([math.inf, -math.inf, math.nan, -1, -1.0, 0, 0.0, 10**18, 1e300, -1e300]),
        st.integers(-(2**TOML_INT_BITS), 2**TOML_INT_BITS - 1),
        _TEXT, st.booleans(),
        st.lists(st.one_of(st.floats(), st.integers(-5, 5), _TEXT), max_size=3),
    )


@st.composite
def mutated_scenarios(draw, simulator: str):
    """(file, mutated data, what was done)."""
    path = draw(st.sampled_from(FILES_BY_SIMULATOR[simulator]))
    data = copy.deepcopy(BASES[path])
    kind = draw(st.sampled_from(["value", "value", "value", "delete", "add", "rename"]))
    if kind in ("value", "delete"):
        where = draw(st.sampled_from(sorted(_paths(data), key=repr)))
        parent, key = _get(data, where[:-1]), where[-1]
        if kind == "value":
            parent[key] = draw(_new_values(parent[key]))
        else:
            del parent[key]
    else:
        where = draw(st.sampled_from(sorted(_tables(data), key=repr)))
        table = _get(data, where)
        if kind == "rename" and table:
            old = draw(st.sampled_from(sorted(table)))
            table[draw(_TEXT.filter(lambda k: k not in table))] = table.pop(old)
        else:
            table[draw(_TEXT.filter(lambda k: k not in table))] = draw(_new_values(None))
    return path, data, f"{kind} at {'.'.join(map(str, where))}"


# -------------------------------------------------------------------------------- property


def _field_name(path: tuple) -> str:
    name = ""
    for key in path:
        name += f"[{key}]" if isinstance(key, int) else (f".{key}" if name else str(key))
    return name


def assert_within_ranges(data: dict, simulator: str) -> None:
    """Every number of an accepted file lies inside its range; integer fields hold ints; bools sit only
    in boolean fields."""
    for path in _paths(data):
        value = _get(data, path)
        name = _field_name(path)
        if isinstance(value, bool):
            assert name in BOOLEAN_FIELDS, f"bool accepted at {name}"
        elif isinstance(value, (int, float)):
            section = "scenario" if path[0] == "scenario" else simulator
            allowed = field_range(section, name)  # KeyError: a numeric value at a field without a range
            assert allowed.low <= value <= allowed.high, f"{name} = {value!r} outside {allowed.describe()}"
            assert isinstance(value, int) or not allowed.integer, f"{name} = {value!r} is not an integer"


def check_mutation(path: Path, data: dict, out_dir: Path) -> str:
    """Load the mutated file; 'error' or 'valid' when the outcome is one of the two allowed ones."""
    file = out_dir / path.name
    text = to_toml(data)
    file.write_text(text)
    assert json.dumps(tomllib.loads(text), sort_keys=True) == json.dumps(data, sort_keys=True)  # the writer is right
    try:
        spec = load_scenario(file)
    except ScenarioError as err:
        message = str(err)
        assert err.source == str(file) and str(file) in message, message
        assert err.field_name and not err.field_name.startswith("<"), message  # a field, not a syntax error
        assert f"'{err.field_name}'" in message and "\n" not in message, message
        return "error"
    assert_within_ranges(data, spec.simulator)
    return "valid"


@pytest.fixture(scope="module")
def out_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("mutated-scenarios")


@pytest.mark.parametrize("simulator", sorted(FILES_BY_SIMULATOR))
def test_mutated_scenario_files_give_a_clear_error_or_a_spec_inside_the_ranges(simulator, out_dir):
    outcomes: Counter = Counter()

    @FUZZ_SETTINGS
    @given(mutation=mutated_scenarios(simulator))
    def check(mutation):
        path, data, _ = mutation
        outcomes[check_mutation(path, data, out_dir)] += 1

    check()
    print(f"{simulator}: {dict(outcomes)} of {EXAMPLES_PER_SIMULATOR} mutations")
    assert outcomes["error"] > 0 and outcomes["valid"] > 0  # both outcomes were exercised


def test_the_shipped_files_lie_inside_the_ranges():
    for path, data in BASES.items():
        assert_within_ranges(data, data["scenario"]["simulator"])
        load_scenario(path)
    assert set(FIELD_RANGES) >= set(FILES_BY_SIMULATOR)
