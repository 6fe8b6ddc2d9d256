"""Unit tests of the monitor's pure parts: telemetry validation, the row model with its
restart-proof totals, the table renderer, JSON lines, options, the metric updater and the
shipped Grafana/Prometheus files."""

from __future__ import annotations

import argparse
import json
import re
from pathlib import Path
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from prometheus_client import generate_latest
from prometheus_client.parser import text_string_to_metric_families

from swarm_service.bus.telemetry import parse_telemetry
from swarm_service.errors import ConfigError
from swarm_service.ops import monitor
from swarm_service.ops.fleet import AgentRow, MonotonicTotal, SwarmModel
from swarm_service.ops.metrics import SwarmMetrics, exported_names
from swarm_service.ops.monitor import (
    COLUMNS,
    parse_host_port,
    render_table,
    resolve_options,
    telemetry_line,
)

ROOT = Path(__file__).resolve().parents[2]


def tele(**kw: Any) -> dict[str, Any]:
    """A telemetry object shaped like swarm_service.agent.runner.Agent.telemetry()."""
    d: dict[str, Any] = {
        "role": "follower", "mode": "GUIDED", "armed": True, "altitude_m": 3.0,
        "formation_error_m": 0.02, "formation_error_raw_leader_m": 0.05, "ticks": 1000,
        "overruns": 1, "skipped": 0,
        "tick_p50_ms": 0.4, "tick_p99_ms": 1.5, "tick_rate_hz": 20.0, "deadline_misses": 2,
        "gain_updates_accepted": 5, "gain_updates_rejected": 3,
        "rejected_by_reason": {"late": 2, "trust_region": 1}, "learner_frozen": False,
        "learner_dropped_samples": 0, "last_update_age_s": 1.5,
        "neighbour_age_s": {"leader": 0.05, "f2": 0.12}, "heartbeat_age_s": 0.3,
        "position_age_s": 0.05, "healthy": True, "learner": "rls", "bus_dropped": 0,
        "zenoh_alive": ["leader", "f2"], "K": [0.1, 0.2, 0.3, 0.4], "gain_rel_err": 0.04,
    }  # fmt: skip
    d.update(kw)
    return d


# ------------------------------------------------------------------ validation


def test_agent_shaped_telemetry_is_clean() -> None:
    clean, bad = parse_telemetry(tele())
    assert bad == []
    assert clean["deadline_misses"] == 2 and clean["rejected_by_reason"] == {"late": 2,
                                                                              "trust_region": 1}


def test_leader_telemetry_without_gain_fields_is_clean() -> None:
    t = tele(role="leader")
    del t["K"], t["gain_rel_err"]
    assert parse_telemetry(t)[1] == []


@pytest.mark.parametrize(("name", "value"), [
    ("deadline_misses", "3"), ("deadline_misses", -1), ("deadline_misses", True),
    ("deadline_misses", 2.5), ("altitude_m", None), ("altitude_m", "high"), ("armed", 1),
    ("rejected_by_reason", {"late": "x"}), ("rejected_by_reason", ["late"]),
    ("rejected_by_reason", {"bad reason with spaces": 1}), ("neighbour_age_s", {"a": "x"}),
    ("zenoh_alive", "leader"), ("K", [1, "x"]), ("mode", 7), ("ticks", 1e3),
])  # fmt: skip
def test_odd_typed_field_is_reported_bad(name: str, value: object) -> None:
    clean, bad = parse_telemetry(tele(**{name: value}))
    assert bad == [name]
    assert name not in clean


def test_missing_required_field_is_reported_bad() -> None:
    t = tele()
    del t["ticks"], t["healthy"]
    assert parse_telemetry(t)[1] == ["healthy", "ticks"]


# ------------------------------------------------------------------ row model


def test_bad_sample_is_counted_and_keeps_previous_values() -> None:
    row = AgentRow("f1")
    row.apply_telemetry(tele(altitude_m=3.0, deadline_misses=2), 10.0)
    bad = row.apply_telemetry(tele(altitude_m="up", deadline_misses=None, ticks=1005), 10.2)
    assert bad == ["altitude_m", "deadline_misses"]
    assert row.bad_samples == 1 and row.samples == 2
    assert row.values["altitude_m"] == 3.0 and row.total("deadline_misses") == 2
    assert row.values["ticks"] == 1005  # the good fields of a bad sample are still taken


def test_completely_foreign_object_never_raises() -> None:
    row = AgentRow("f1")
    bad = row.apply_telemetry({"hello": [1, {"x": None}], "ticks": {"no": 1}}, 1.0)
    assert "ticks" in bad and row.bad_samples == 1
    render_table([row], now=2.0)  # and it still renders


def test_totals_survive_a_restart_detected_by_ticks_going_down() -> None:
    row = AgentRow("f1")
    row.apply_telemetry(tele(ticks=1000, deadline_misses=7, gain_updates_accepted=4), 50.0)
    # New process: ticks from 0, counters reset, yet misses already back at 9 > 7.
    row.apply_telemetry(tele(ticks=20, deadline_misses=9, gain_updates_accepted=1), 60.0)
    assert row.restarts == 1
    assert row.total("deadline_misses") == 16 and row.total("gain_updates_accepted") == 5


def test_totals_survive_a_restart_detected_by_a_counter_going_down() -> None:
    row = AgentRow("f1")
    row.apply_telemetry(tele(ticks=100, skipped=0, deadline_misses=7), 10.0)
    row.apply_telemetry(tele(ticks=104, skipped=0, deadline_misses=1), 10.2)
    assert row.restarts == 1 and row.total("deadline_misses") == 8


def test_restart_behind_a_long_outage_is_found_by_the_loop_start_estimate() -> None:
    # Old process: ran 10 s.  Outage of 600 s; the new process has run 300 s (ticks 6000 >
    # 200) and counted past the old totals.  Ticks and counters went up: only the start
    # estimate (t_rx - ticks/rate) shows a new process.
    row = AgentRow("f1")
    row.apply_telemetry(tele(ticks=200, deadline_misses=3,
                             rejected_by_reason={"late": 3}, gain_updates_rejected=3), 10.0)
    row.set_alive(False)
    row.set_alive(True)
    row.apply_telemetry(tele(ticks=6000, deadline_misses=5,
                             rejected_by_reason={"late": 4}, gain_updates_rejected=4), 610.0)
    assert row.restarts == 1
    assert row.total("deadline_misses") == 8
    assert row.rejected_by_reason() == {"late": 7} and row.total("gain_updates_rejected") == 7


def test_link_flap_with_the_same_process_is_not_a_restart() -> None:
    row = AgentRow("f1")
    row.set_alive(True)
    row.apply_telemetry(tele(ticks=200, skipped=0, deadline_misses=3), 10.0)
    row.set_alive(False)
    row.set_alive(True)  # rejoined after 30 s; the same loop kept ticking
    row.apply_telemetry(tele(ticks=800, skipped=0, deadline_misses=4), 40.0)
    assert row.restarts == 0 and row.total("deadline_misses") == 4
    assert (row.joins, row.leaves) == (2, 1)


def test_stopped_process_that_skipped_ticks_is_not_a_restart() -> None:
    row = AgentRow("f1")
    row.apply_telemetry(tele(ticks=200, skipped=0), 10.0)
    # SIGSTOP for 20 s: the loop counts the missed periods as skipped, so the estimate holds.
    row.apply_telemetry(tele(ticks=204, skipped=400), 30.2)
    assert row.restarts == 0


def test_new_rejection_reason_after_restart_starts_its_own_total() -> None:
    row = AgentRow("f1")
    row.apply_telemetry(tele(ticks=500, rejected_by_reason={"late": 5}), 1.0)
    row.apply_telemetry(tele(ticks=3, rejected_by_reason={"non_finite": 1}), 2.0)
    assert row.rejected_by_reason() == {"late": 5, "non_finite": 1}


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.booleans(), st.integers(0, 50)), min_size=1, max_size=40))
def test_total_never_decreases_and_sums_every_incarnation(steps: list[tuple[bool, int]]) -> None:
    """Each step: (restart before it?, increment).  The agent's raw count restarts at 0."""
    t = MonotonicTotal()
    raw, expected, prev = 0, 0, 0
    for restart, inc in steps:
        if restart:
            t.restart()
            raw = 0
        raw += inc
        expected += inc
        assert t.update(raw) >= prev
        prev = t.value
    assert t.value == expected


def test_model_tracks_liveliness() -> None:
    m = SwarmModel(["leader", "f1"])
    m.sync_alive({"f1"})
    assert not m.row("leader").alive and m.row("f1").alive
    m.set_alive("stranger", True)  # not a member: ignored
    assert set(m.rows) == {"leader", "f1"} and not m.seen_all()


# ------------------------------------------------------------------ renderer


def _model() -> SwarmModel:
    m = SwarmModel(["leader", "f1", "f2"])
    lead = tele(role="leader", deadline_misses=0, gain_updates_accepted=0,
                gain_updates_rejected=0, rejected_by_reason={}, last_update_age_s=-1.0,
                neighbour_age_s={})
    del lead["K"], lead["gain_rel_err"]
    m.apply_telemetry("leader", lead, 100.0)
    m.apply_telemetry("f1", tele(), 100.1)
    m.sync_alive({"leader", "f1"})
    return m


def test_table_is_fixed_width_with_one_row_per_agent() -> None:
    text = render_table(list(_model().rows.values()), now=100.3)
    lines = text.split("\n")
    assert len(lines) == 4
    assert lines[0].split() == [c.title for c in COLUMNS]
    width = sum(c.width for c in COLUMNS) + len(COLUMNS) - 1
    assert all(len(line) <= width for line in lines)
    f1 = lines[2].split()
    assert f1[:4] == ["f1", "follower", "GUIDED", "yes"]
    assert f1[8:11] == ["2", "5", "3"]  # misses, accepted, rejected
    assert "0.12s" in f1  # the oldest neighbour state
    assert lines[3].split()[-4:] == ["gone", "-", "-", "never"]
    # Column starts line up under the header.
    start = lines[0].index("MISSES") + len("MISSES")
    assert lines[2][start - 1] == "2" and lines[2][start] == " "
    assert "\x1b" not in text


def test_table_shows_no_colour_unless_asked() -> None:
    rows = list(_model().rows.values())
    assert "\x1b[" not in render_table(rows, now=100.3, colour=False)
    coloured = render_table(rows, now=100.3, colour=True)
    assert "\x1b[31mgone" in coloured and "\x1b[32malive" in coloured


def test_hostile_text_cannot_inject_terminal_escapes() -> None:
    m = SwarmModel(["f1"])
    m.apply_telemetry("f1", tele(mode="\x1b[2J\x1b]0;pwned\x07GUIDED"), 1.0)
    text = render_table(list(m.rows.values()), now=1.0)
    assert "\x1b" not in text and "\x07" not in text


def test_json_line_carries_agent_time_fields_and_alive() -> None:
    m = _model()
    row = m.row("f1")
    raw = tele(extra_field="kept")
    line = telemetry_line(row, raw, seq=7, sent_at_s=1.5, received_at_s=2.5, bad_fields=[])
    obj = json.loads(line)
    assert "\n" not in line
    assert obj["agent"] == "f1" and obj["alive"] is True and obj["received_at_s"] == 2.5
    assert obj["fields"] == raw
    assert obj["totals"]["deadline_misses"] == 2


# ------------------------------------------------------------------ options


def _args(**kw: Any) -> argparse.Namespace:
    p = argparse.ArgumentParser()
    sub = p.add_subparsers(dest="cmd")
    monitor.add_parser(sub)
    argv = ["monitor"]
    for k, v in kw.items():
        flag = "--" + k.replace("_", "-")
        if v is True:
            argv.append(flag)
        elif isinstance(v, list):
            for x in v:
                argv += [flag, x]
        else:
            argv += [flag, str(v)]
    return p.parse_args(argv)


def test_config_gives_swarm_members_and_every_agents_listener() -> None:
    o = resolve_options(_args(config=ROOT / "deploy" / "swarm.toml"))
    assert o.swarm == "demo" and o.members == ("leader", "f1", "f2")
    assert [str(e) for e in o.bus.connect] == [
        "tcp/127.0.0.1:7450", "tcp/127.0.0.1:7451", "tcp/127.0.0.1:7452"]
    assert not o.bus.multicast_scouting and o.interval_s == 0.5 and o.duration_s is None


def test_explicit_connect_replaces_the_configs_endpoints() -> None:
    o = resolve_options(_args(config=ROOT / "deploy" / "swarm.toml",
                              connect=["tcp/10.0.0.5:7447"], prometheus="0.0.0.0:9108"))
    assert [str(e) for e in o.bus.connect] == ["tcp/10.0.0.5:7447"]
    assert o.prometheus == ("0.0.0.0", 9108)


@pytest.mark.parametrize("kw", [
    {"swarm": "demo"},  # no members, no config
    {"members": "a,b"},  # no swarm
    {"swarm": "demo", "members": "a,a"},
    {"swarm": "demo", "members": "a,b/c"},
    {"swarm": "de mo", "members": "a"},
    {"swarm": "demo", "members": "a", "interval_s": 0},
    {"swarm": "demo", "members": "a", "duration_s": -1},
    {"swarm": "demo", "members": "a", "connect": ["tcp/127.0.0.1"]},
    {"swarm": "demo", "members": "a", "prometheus": "9108"},
    {"config": "/nonexistent/swarm.toml"},
])  # fmt: skip
def test_bad_options_are_config_errors(kw: dict[str, Any]) -> None:
    with pytest.raises(ConfigError):
        resolve_options(_args(**kw))


@pytest.mark.parametrize(("text", "want"), [
    ("0.0.0.0:9108", ("0.0.0.0", 9108)), ("localhost:1", ("localhost", 1)),
    ("[::]:9108", ("::", 9108)),
])  # fmt: skip
def test_host_port(text: str, want: tuple[str, int]) -> None:
    assert parse_host_port(text) == want


# ------------------------------------------------------------------ metric updater


def _scrape(metrics: SwarmMetrics) -> dict[tuple[str, tuple[tuple[str, str], ...]], float]:
    out = {}
    for fam in text_string_to_metric_families(generate_latest(metrics.registry).decode()):
        for s in fam.samples:
            out[(s.name, tuple(sorted(s.labels.items())))] = s.value
    return out


def test_metrics_follow_rows_and_counters_stay_monotonic_across_restart() -> None:
    metrics = SwarmMetrics(["f1"])
    row = AgentRow("f1")
    row.set_alive(True)
    row.apply_telemetry(tele(ticks=1000, deadline_misses=7, rejected_by_reason={"late": 4},
                             gain_updates_rejected=4, tick_p50_ms=0.4), 10.0)
    metrics.observe(row)
    metrics.refresh([row], 10.5, {"malformed": 2})
    s = _scrape(metrics)
    assert s[("swarm_deadline_misses_total", (("agent", "f1"),))] == 7
    assert s[("swarm_gain_updates_rejected_total", (("agent", "f1"), ("reason", "late")))] == 4
    assert s[("swarm_gain_updates_accepted_total", (("agent", "f1"),))] == 5
    assert s[("swarm_agent_alive", (("agent", "f1"),))] == 1
    assert s[("swarm_tick_p99_seconds", (("agent", "f1"),))] == pytest.approx(1.5e-3)
    assert s[("swarm_formation_error_meters", (("agent", "f1"),))] == pytest.approx(0.02)
    assert s[("swarm_formation_error_raw_leader_meters", (("agent", "f1"),))] == pytest.approx(
        0.05)
    assert s[("swarm_telemetry_age_seconds", (("agent", "f1"),))] == pytest.approx(0.5)
    assert s[("swarm_monitor_dropped_payloads_total", (("reason", "malformed"),))] == 2
    assert s[("swarm_tick_seconds_count", (("agent", "f1"),))] == 1
    assert s[("swarm_tick_seconds_bucket", (("agent", "f1"), ("le", "0.0005")))] == 1
    # Restart: the agent reports 1 miss; the counter goes to 8, never back to 1.
    row.apply_telemetry(tele(ticks=10, deadline_misses=1, rejected_by_reason={},
                             gain_updates_rejected=0), 20.0)
    metrics.observe(row)
    s = _scrape(metrics)
    assert s[("swarm_deadline_misses_total", (("agent", "f1"),))] == 8
    assert s[("swarm_gain_updates_rejected_total", (("agent", "f1"), ("reason", "late")))] == 4
    assert s[("swarm_agent_restarts_total", (("agent", "f1"),))] == 1


def test_stale_tick_time_of_a_bad_sample_is_not_observed_again() -> None:
    metrics = SwarmMetrics(["f1"])
    row = AgentRow("f1")
    metrics.observe(row, row.apply_telemetry(tele(), 1.0))
    metrics.observe(row, row.apply_telemetry(tele(tick_p50_ms="slow"), 1.2))
    s = _scrape(metrics)
    assert s[("swarm_tick_seconds_count", (("agent", "f1"),))] == 1
    assert s[("swarm_bad_telemetry_total", (("agent", "f1"),))] == 1


def test_metrics_live_on_their_own_registry() -> None:
    from prometheus_client import REGISTRY

    SwarmMetrics(["f1"])
    SwarmMetrics(["f1"])  # a second one would clash on the global registry
    assert REGISTRY.get_sample_value("swarm_deadline_misses_total", {"agent": "f1"}) is None


def test_exported_names_are_exactly_what_a_scrape_holds() -> None:
    metrics = SwarmMetrics(["f1"])
    row = AgentRow("f1")
    row.apply_telemetry(tele(failsafe="NOMINAL"), 1.0)
    metrics.observe(row)
    metrics.refresh([row], 1.1, {"malformed": 1})
    scraped = {name for name, _ in _scrape(metrics)}
    assert not any(n.endswith("_created") for n in scraped)  # creation times are noise
    assert scraped == exported_names()
    assert any("deadline_misses" in n for n in scraped)
    assert {"swarm_gain_updates_accepted_total", "swarm_gain_updates_rejected_total"} <= scraped


def test_failsafe_and_flight_mode_are_one_labelled_series_per_agent() -> None:
    metrics = SwarmMetrics(["f1"])
    row = AgentRow("f1")
    row.apply_telemetry(tele(failsafe="NOMINAL", mode="GUIDED"), 1.0)
    metrics.observe(row)
    row.apply_telemetry(tele(failsafe="LEADER_HOLD", mode="GUIDED"), 1.2)
    metrics.observe(row)
    got = {k: v for k, v in _scrape(metrics).items()
           if k[0] in ("swarm_failsafe_state", "swarm_flight_mode")}
    assert got == {
        ("swarm_failsafe_state", (("agent", "f1"), ("state", "LEADER_HOLD"))): 1.0,
        ("swarm_flight_mode", (("agent", "f1"), ("mode", "GUIDED"))): 1.0,
    }
    row.apply_telemetry(tele(failsafe="OVERRIDE\x1b[2J" + "X" * 40, mode="LAND"), 1.4)
    metrics.observe(row)
    states = [dict(k[1])["state"] for k in _scrape(metrics) if k[0] == "swarm_failsafe_state"]
    assert len(states) == 1 and states[0].startswith("OVERRIDE?") and len(states[0]) <= 16


# ------------------------------------------------------------------ deploy files

_METRIC_RE = re.compile(r"\bswarm_[a-z0-9_]+")


def _exprs(panels: list[dict[str, Any]]) -> list[tuple[str, str]]:
    out = []
    for p in panels:
        out += _exprs(p.get("panels", []))
        out += [(p["title"], t["expr"]) for t in p.get("targets", [])]
    return out


def test_grafana_dashboard_queries_only_exported_metrics() -> None:
    dash = json.loads((ROOT / "deploy" / "grafana-dashboard.json").read_text())
    assert dash["schemaVersion"] >= 36
    assert [i["name"] for i in dash["__inputs"]] == ["DS_PROMETHEUS"]
    exprs = _exprs(dash["panels"])
    assert len(exprs) >= 8
    names = exported_names()
    for title, expr in exprs:
        used = set(_METRIC_RE.findall(expr))
        assert used, f"panel {title!r} queries no swarm metric: {expr}"
        assert used <= names, f"panel {title!r} uses unknown {sorted(used - names)}"
    for p in dash["panels"]:
        if p["type"] != "row":
            assert p["datasource"]["uid"] == "${DS_PROMETHEUS}", p["title"]
    titles = " ".join(t.lower() for t, _ in exprs)
    for want in ("deadline misses", "accepted", "rejected by reason", "formation error",
                 "p99", "link health", "failsafe mode", "flight mode"):
        assert want in titles
    used_all = {m for _, e in exprs for m in _METRIC_RE.findall(e)}
    assert {"swarm_deadline_misses_total", "swarm_gain_updates_rejected_total",
            "swarm_formation_error_meters", "swarm_tick_p99_seconds",
            "swarm_agent_alive", "swarm_failsafe_state", "swarm_flight_mode",
            "swarm_gain_rel_err_ratio"} <= used_all
    for title, expr in exprs:  # one query, one quantity: no sums of different counters
        assert len(set(_METRIC_RE.findall(expr))) == 1 or "_sum" in expr, (title, expr)
    assert len({p["id"] for p in dash["panels"]}) == len(dash["panels"])


def test_prometheus_config_scrapes_the_monitor_port() -> None:
    text = (ROOT / "deploy" / "prometheus.yml").read_text()
    assert "swarm monitor" in text and "--prometheus 0.0.0.0:9108" in text
    assert re.search(r"targets:\s*\[\"[^\"]+:9108\"\]", text)
    assert re.search(r"metrics_path:\s*/metrics", text)


def test_failsafe_column_shows_the_mode_and_a_frozen_learner() -> None:
    m = SwarmModel(["leader", "f1", "f2"])
    m.apply_telemetry("f1", tele(failsafe="LEADER_HOLD"), 100.0)
    m.apply_telemetry("f2", tele(failsafe="NOMINAL", learner_frozen=True,
                                 learner_frozen_reason="p_diverged"), 100.0)
    m.sync_alive({"f1", "f2"})
    lines = render_table(list(m.rows.values()), now=100.1).split("\n")
    col = [c.title for c in COLUMNS].index("FAILSAFE")
    cells = {line.split()[0]: line.split()[col] for line in lines[1:]}
    assert cells["f1"] == "LEADER_HOLD" and cells["f2"] == "FROZEN" and cells["leader"] == "-"
    coloured = render_table(list(m.rows.values()), now=100.1, colour=True)
    assert "\x1b[33mLEADER_HOLD" in coloured


def test_monitor_shows_a_learner_error_and_the_disk_errors_of_an_agent() -> None:
    """#14 (6, 7): an agent on a full disk counts what it could not write; a failed learner
    freezes with its reason.  The table says both."""
    m = SwarmModel(["leader", "f1", "f2"])
    m.apply_telemetry("f1", tele(failsafe="NOMINAL", learner_frozen=True,
                                 learner_frozen_reason="learner_error",
                                 learner_error="RuntimeError: critic update failed",
                                 gain_save_errors=2, log_write_errors=40), 100.0)
    assert parse_telemetry(tele(learner_error="x", gain_save_errors=1, log_write_errors=0))[1] \
        == []
    assert parse_telemetry(tele(gain_save_errors=-1))[1] == ["gain_save_errors"]
    m.apply_telemetry("f2", tele(failsafe="NOMINAL", gain_save_errors=0, log_write_errors=0),
                      100.0)
    m.sync_alive({"f1", "f2"})
    lines = render_table(list(m.rows.values()), now=100.1).split("\n")
    titles = [c.title for c in COLUMNS]
    cells = {line.split()[0]: line.split() for line in lines[1:]}
    assert cells["f1"][titles.index("FAILSAFE")] == "LEARN_ERR"
    assert cells["f1"][titles.index("DISK_ERR")] == "42"
    assert cells["f2"][titles.index("DISK_ERR")] == "0"
    assert cells["f2"][titles.index("FAILSAFE")] == "NOMINAL"
    coloured = render_table(list(m.rows.values()), now=100.1, colour=True)
    assert "\x1b[31mLEARN_ERR" in coloured and "\x1b[33m      42" in coloured


def test_metrics_and_monitor_share_the_row_model_without_importing_each_other() -> None:
    import ast

    for name, other in (("metrics", "monitor"), ("fleet", "monitor"), ("fleet", "metrics")):
        tree = ast.parse((ROOT / "swarm_service" / "ops" / f"{name}.py").read_text())
        imported = {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)}
        assert f"swarm_service.ops.{other}" not in imported, (name, other)
