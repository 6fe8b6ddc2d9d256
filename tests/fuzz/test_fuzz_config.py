"""The config parser under hostile input: broken TOML text, mutated valid files and valid
structures with values of the wrong type raise only ``ConfigError`` with a one-line message
that names the key; ``swarm agent --config broken.toml`` exits 2 with one clear line.

Hand-picked bad values per key live in tests/unit/test_agent_config.py; this adds the
property over random input."""

from __future__ import annotations

import copy
import datetime as dt
import json
import re
import subprocess
import sys
import tomllib
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from swarm_service import config
from swarm_service.errors import ConfigError

EXAMPLE = Path(__file__).resolve().parents[2] / "deploy" / "swarm.toml"
EXAMPLE_TEXT = EXAMPLE.read_text()
EXAMPLE_DATA = tomllib.loads(EXAMPLE_TEXT)
#: "key.path[0].sub: message" -- one line, starting with the key it is about.
_MESSAGE = re.compile(r"^[^\s:][^\n]*?: [^\n]+$")
_FILE_MESSAGE = re.compile(r"^\S+: (cannot read|not UTF-8 text|invalid TOML)[^\n]*$")


def _check_message(e: ConfigError, file_level_ok: bool = False) -> str:
    msg = str(e)
    assert len(msg) <= 400, msg[:500]
    if file_level_ok and _FILE_MESSAGE.match(msg):
        return msg
    assert _MESSAGE.match(msg), msg
    return msg


def _load_text(tmp_path: Path, text: str | bytes) -> config.SwarmConfig | None:
    p = tmp_path / "fuzz.toml"
    if isinstance(text, str):
        p.write_text(text, encoding="utf-8", errors="surrogatepass")
    else:
        p.write_bytes(text)
    try:
        return config.load(p)
    except ConfigError as e:  # anything else escapes and fails the test
        _check_message(e, file_level_ok=True)
        return None


@settings(max_examples=300, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.one_of(st.text(max_size=300), st.binary(max_size=300)))
def test_random_text_is_a_config_error_never_another_exception(tmp_path: Path,
                                                              text: str | bytes) -> None:
    _load_text(tmp_path, text)  # a ConfigError with a clear message, or a (rare) valid config


@settings(max_examples=400, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.lists(st.tuples(st.integers(0, len(EXAMPLE_TEXT)), st.integers(0, 12),
                          st.text(alphabet='=[]{}",.\n#\'-+0123456789eEinfa _x', max_size=6)),
                min_size=1, max_size=4))
def test_mutated_example_files_load_or_fail_with_a_config_error(
    tmp_path: Path, edits: list[tuple[int, int, str]]
) -> None:
    text = EXAMPLE_TEXT
    for pos, cut, ins in edits:
        pos %= len(text) + 1
        text = text[:pos] + ins + text[pos + cut:]
    _load_text(tmp_path, text)


# ------------------------------------------------------------------ structures


def _paths(obj: Any, prefix: tuple[Any, ...] = ()) -> list[tuple[Any, ...]]:
    out: list[tuple[Any, ...]] = []
    if isinstance(obj, dict):
        for k, v in obj.items():
            out.append((*prefix, k))
            out += _paths(v, (*prefix, k))
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            out.append((*prefix, i))
            out += _paths(v, (*prefix, i))
    return out


PATHS = _paths(EXAMPLE_DATA)
_HUGE = 10**5000  # more digits than Python will print by default

toml_scalars = st.one_of(
    st.booleans(),
    st.integers(min_value=-(2**70), max_value=2**70),
    st.sampled_from([1, -1]).map(lambda sign: sign * _HUGE),  # (a repr would raise)
    st.sampled_from([10**400, 2**63, -(2**63) - 1]),
    st.floats(),  # NaN and ±inf included
    st.text(max_size=20),
    st.datetimes(), st.dates(), st.times(),
)
toml_values = st.recursive(
    toml_scalars,
    lambda inner: st.one_of(st.lists(inner, max_size=4),
                            st.dictionaries(st.text(max_size=8), inner, max_size=4)),
    max_leaves=8,
)


def _kind(v: Any) -> str:
    if isinstance(v, bool):
        return "bool"
    if isinstance(v, int | float):
        return "number"
    if isinstance(v, str):
        return "str"
    if isinstance(v, list):
        return "list"
    if isinstance(v, dict):
        return "table"
    assert isinstance(v, dt.datetime | dt.date | dt.time)
    return "datetime"


def _get(obj: Any, path: tuple[Any, ...]) -> Any:
    for p in path:
        obj = obj[p]
    return obj


@settings(max_examples=800, deadline=None)
@given(st.sampled_from(PATHS), toml_values)
def test_a_value_of_the_wrong_type_anywhere_is_a_config_error_naming_its_key(
    path: tuple[Any, ...], value: Any
) -> None:
    data = copy.deepcopy(EXAMPLE_DATA)
    parent = _get(data, path[:-1])
    original = parent[path[-1]]
    parent[path[-1]] = value
    try:
        config.parse(data, "fuzz.toml")
    except ConfigError as e:
        msg = _check_message(e)
        if _kind(value) != _kind(original) and not isinstance(original, list | dict):
            # a scalar of the wrong type is refused at that key, and the message says so
            # (an element of a list of numbers or names is reported as that list's key)
            key = next(p for p in reversed(path) if isinstance(p, str))
            assert key in msg.split(": ", 1)[0], (path, msg)
        return
    # accepted: then the value had the right kind (ints count as numbers)
    assert _kind(value) == _kind(original) or isinstance(original, list | dict), (path, value)


@settings(max_examples=300, deadline=None)
@given(st.sampled_from([p for p in PATHS if isinstance(p[-1], str)] + [()]),
       st.text(min_size=1, max_size=12), toml_values)
def test_an_unknown_key_anywhere_is_a_config_error_naming_it(
    path: tuple[Any, ...], key: str, value: Any
) -> None:
    data = copy.deepcopy(EXAMPLE_DATA)
    table = _get(data, path)
    if not isinstance(table, dict) or key in table:
        return
    table[key] = value
    with pytest.raises(ConfigError) as ei:
        config.parse(data, "fuzz.toml")
    msg = _check_message(ei.value)
    head = msg.split(": ", 1)[0]
    quoted = json.dumps(key, ensure_ascii=False)  # keys that are not bare are quoted
    assert (head in (key, quoted) or head.endswith((f".{key}", f".{quoted}"))
            or (len(quoted) > 80 and quoted[:70] in head)), msg


# ------------------------------------------------------------------ the CLI


@pytest.mark.parametrize(("text", "expect"), [
    ("version = = 1\n", "invalid TOML"),
    (EXAMPLE_TEXT.replace("version = 1", "version = 1" + "0" * 5000), "invalid TOML"),
    (EXAMPLE_TEXT.replace("Q_diag = [0.5", "Q_diag = [1" + "0" * 400),
     "weights.Q_diag: expected a non-empty list of finite numbers"),
    (EXAMPLE_TEXT.replace("Q_accel = 0.5", "Q_accel = nan"), "weights.Q_accel: expected a finite"),
    ("\xff\xfe", None),
])
def test_swarm_agent_with_a_broken_config_exits_2_with_one_clear_line(
    tmp_path: Path, text: str, expect: str | None
) -> None:
    p = tmp_path / "broken.toml"
    if expect is None:
        p.write_bytes(b"\xff\xfe\x00garbage")
        expect = "not UTF-8"
    else:
        p.write_text(text)
    r = subprocess.run([sys.executable, "-m", "swarm_service.cli", "agent", "--config", str(p),
                        "--id", "f1"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr[-2000:]
    assert lines[0].startswith("swarm agent: error: ") and expect in lines[0], lines[0][:300]
    assert len(lines[0]) <= 400
