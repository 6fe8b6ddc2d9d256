"""``swarm monitor``'s table fits the terminal, shows the formation error in cm, says "never"
as null in JSON, and ``--headless`` serves metrics without printing a table."""

import json
import subprocess
import sys
import time
import urllib.request

import pytest

from swarm_service.ops.fleet import SwarmModel
from swarm_service.ops.monitor import COLUMNS, fit_columns, render_table, telemetry_line


def _model():
    m = SwarmModel(["leader", "f1"])
    fields = {"role": "follower", "mode": "GUIDED", "armed": True, "altitude_m": 2.5,
              "formation_error_m": 0.0234, "failsafe": "LEADER_HOLD", "deadline_misses": 2,
              "last_update_age_s": -1.0}
    m.apply_telemetry("f1", fields, 10.0)
    return m, fields


@pytest.mark.parametrize("width", [60, 80, 100, 120])
def test_every_line_fits_the_width_and_the_essentials_stay(width):
    m, _ = _model()
    lines = render_table(list(m.rows.values()), now=10.2, title="swarm demo: x" * 20,
                         width=width).split("\n")
    assert all(len(ln) <= width for ln in lines), [len(ln) for ln in lines]
    head = lines[1].split()
    for kept in ("AGENT", "FERR_CM", "MODE", "ALT_M", "FAILSAFE"):
        assert kept in head
    assert "columns hidden" in lines[0]


def test_a_wide_terminal_or_a_pipe_gets_every_column():
    assert fit_columns(None) == list(range(len(COLUMNS)))
    full = sum(c.width for c in COLUMNS) + len(COLUMNS) - 1
    assert fit_columns(full) == list(range(len(COLUMNS)))
    assert len(fit_columns(full - 1)) == len(COLUMNS) - 1
    assert [COLUMNS[i].title for i in fit_columns(5)] == ["AGENT"]


def test_the_formation_error_is_in_cm_and_the_failsafe_is_shown():
    m, _ = _model()
    lines = render_table(list(m.rows.values()), now=10.2, width=80).split("\n")
    assert lines[0].endswith("columns hidden (wider terminal or --json for all)")
    head = lines[1].split()
    f1 = dict(zip(head, lines[3].split(), strict=False))
    assert f1["FERR_CM"] == "2.3"
    assert "LEADER_HOLD" in lines[3]


def test_never_updated_is_null_in_the_json_line():
    m, fields = _model()
    doc = json.loads(telemetry_line(m.row("f1"), fields, seq=1, sent_at_s=1.0,
                                    received_at_s=2.0, bad_fields=[]))
    assert doc["fields"]["last_update_age_s"] is None
    assert doc["fields"]["formation_error_m"] == 0.0234


@pytest.mark.slow
@pytest.mark.multiproc
def test_headless_serves_metrics_and_prints_no_table(free_port):
    prom, zen = free_port(), free_port()
    p = subprocess.Popen([sys.executable, "-m", "swarm_service.cli", "monitor", "--swarm", "hl",
                          "--members", "leader,f1", "--connect", f"tcp/127.0.0.1:{zen}",
                          "--prometheus", f"127.0.0.1:{prom}", "--headless", "--interval-s",
                          "0.1", "--duration-s", "4"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 30
        body = None
        while body is None:
            assert time.monotonic() < deadline and p.poll() is None
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{prom}/metrics", timeout=2) as r:
                    body = r.read().decode()
            except OSError:
                time.sleep(0.2)
        out, err = p.communicate(timeout=30)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait(10)
    assert p.returncode == 0, err
    assert "swarm_" in body
    assert out == "", out


def test_headless_needs_prometheus(capsys):
    from swarm_service import cli

    assert cli.main(["monitor", "--swarm", "s", "--members", "a", "--headless"]) == 2
    assert "--headless" in capsys.readouterr().err
