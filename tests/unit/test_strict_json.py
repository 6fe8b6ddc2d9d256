"""Every JSON the ``swarm`` commands print or write is strict (RFC 8259): a non-finite number
is ``null``, never ``NaN`` or ``Infinity`` (which JavaScript's and jq's parsers reject)."""

import json
import math
from pathlib import Path

import numpy as np
import pytest

from swarm_service.agent.runlog import strict_dumps
from swarm_service.ops.demo import demo_verdict
from swarm_service.ops.fleet import AgentRow
from swarm_service.ops.monitor import gain_line, liveliness_line, telemetry_line


def strict_loads(text):
    def reject(name):
        raise ValueError(f"not strict JSON: {name}")
    return json.loads(text, parse_constant=reject)


def test_the_strict_parser_rejects_what_python_writes_by_default():
    with pytest.raises(ValueError, match="Infinity"):
        strict_loads(json.dumps({"rel_err": math.inf}))


def test_non_finite_numbers_and_numpy_values_become_null_or_plain_numbers():
    doc = {"a": math.nan, "b": [math.inf, -math.inf, 1.5], "c": np.float64(np.inf),
           "d": np.array([1.0, np.nan]), "e": np.int64(3), "f": (np.float32(2.0),)}
    assert strict_loads(strict_dumps(doc)) == {"a": None, "b": [None, None, 1.5], "c": None,
                                               "d": [1.0, None], "e": 3, "f": [2.0]}


def test_the_demo_summary_in_json_is_strict(capsys):
    summary = {"run_dir": "r", "leader": {}, "formation_reached": False,
               "followers": [{"id": "f1", "time_to_formation_s": math.nan,
                              "gain_rel_err": math.inf}]}
    demo_verdict(summary, Path("r"), as_json=True)
    s = strict_loads(capsys.readouterr().out)
    assert s["followers"][0]["time_to_formation_s"] is None
    assert s["followers"][0]["gain_rel_err"] is None


def test_the_monitor_json_lines_are_strict():
    row = AgentRow("f1")
    lines = [
        telemetry_line(row, {"formation_error_m": 0.01}, seq=1, sent_at_s=1.0,
                       received_at_s=math.nan, bad_fields=[]),
        gain_line("f1", accepted=False, reason="not_finite", k_old=[1.0, 2.0],
                  k_new=[math.nan, math.inf], compute_time_s=math.inf, seq=2, sent_at_s=1.0,
                  received_at_s=2.0),
        liveliness_line("f1", True, math.nan),
    ]
    docs = [strict_loads(ln) for ln in lines]
    assert docs[0]["received_at_s"] is None
    assert docs[1]["k_new"] == [None, None] and docs[1]["compute_time_s"] is None
    assert docs[2]["received_at_s"] is None
