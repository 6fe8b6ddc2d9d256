from pathlib import Path

import pytest

from swarm_service import config
from swarm_service.errors import ConfigError

EXAMPLE = Path(__file__).resolve().parents[2] / "deploy" / "swarm.toml"


def parse_text(tmp_path, text):
    p = tmp_path / "s.toml"
    p.write_text(text)
    return config.load(p)


BASE = """
version = 1
[swarm]
name = "t"
[[agents]]
id = "leader"
role = "leader"
mavlink = "tcp:127.0.0.1:5760"
sysid = 1
[[agents]]
id = "f1"
role = "follower"
mavlink = "tcp:127.0.0.1:5770"
sysid = 2
offset_m = 1.0
neighbours = ["leader"]
"""


def test_the_deploy_example_parses_with_its_documented_values():
    c = config.load(EXAMPLE)
    assert c.name == "demo"
    assert [a.id for a in c.agents] == ["leader", "f1", "f2"]
    assert c.leader.id == "leader"
    assert c.agent("f2").offset_m == -1.0
    assert c.timing.period_s == 0.05
    assert c.learner.kind == "rls"


def test_defaults_fill_everything_but_the_required_fields(tmp_path):
    c = parse_text(tmp_path, BASE)
    assert c.zenoh.multicast_scouting is False
    assert c.Q_diag == (0.5, 5.0, 40.0, 20.0)


@pytest.mark.parametrize(("edit", "message"), [
    (("sysid = 2", "sysid = 1"), "agents[1].sysid: SYSID 1 is already used by 'leader'"),
    (("sysid = 2", 'sysid = "two"'), "agents[1].sysid: expected an integer"),
    (("offset_m = 1.0", "offset_m = nan"), "agents[1].offset_m: expected a finite number"),
    (("[swarm]", "[swarm]\nbogus = 1"), "swarm.bogus: unknown key"),
    (("version = 1", "version = 2"), "version: this swarm-service reads version 1"),
    (('role = "follower"', 'role = "wingman"'), "agents[1].role: expected one of"),
    (('neighbours = ["leader"]', 'neighbours = ["ghost"]'), "agents[1].neighbours: unknown"),
    (('name = "t"', 'name = "a/b"'), "swarm.name: expected a name"),
    (("[swarm]", "[timing]\nperiod_s = 0\n[swarm]"), "timing.period_s: expected a number in"),
    (('mavlink = "tcp:127.0.0.1:5770"\n', ""), "agents[1].mavlink: required key is missing"),
])
def test_every_bad_key_or_value_is_an_error_that_names_it(tmp_path, edit, message):
    text = BASE.replace(edit[0], edit[1], 1)
    with pytest.raises(ConfigError) as e:
        parse_text(tmp_path, text)
    assert message in str(e.value)


def test_broken_toml_and_missing_files_are_clear_errors(tmp_path):
    with pytest.raises(ConfigError, match="invalid TOML"):
        parse_text(tmp_path, "version = = 1")
    with pytest.raises(ConfigError, match="cannot read"):
        config.load(tmp_path / "nope.toml")
    (tmp_path / "b.toml").write_bytes(b"\xff\xfe")
    with pytest.raises(ConfigError, match="UTF-8"):
        config.load(tmp_path / "b.toml")


def test_paper_switching_preset_alternates_the_two_followers(tmp_path):
    text = BASE + """
[[agents]]
id = "f2"
role = "follower"
mavlink = "tcp:127.0.0.1:5780"
sysid = 3
[topology]
kind = "switching"
preset = "paper"
dwell_s = 0.5
"""
    c = parse_text(tmp_path, text)
    assert config.neighbours_at(c, "f1", 0.2) == ("leader",)
    assert config.neighbours_at(c, "f2", 0.2) == ()
    assert config.neighbours_at(c, "f2", 0.7) == ("leader",)


def test_unknown_agent_id_lists_the_known_ones(tmp_path):
    c = parse_text(tmp_path, BASE)
    with pytest.raises(ConfigError, match="known: leader, f1"):
        c.agent("zz")


# ------------------------------------------------------------------ #14.8: unflyable configs

F2 = """
[[agents]]
id = "f2"
role = "follower"
mavlink = "tcp:127.0.0.1:5780"
sysid = 3
offset_m = -1.0
neighbours = ["f1"]
"""


@pytest.mark.parametrize(("text", "message"), [
    (BASE.replace("[swarm]", "[timing]\nperiod_s = 0.1\nneighbour_stale_s = 0.05\n[swarm]"),
     "timing.neighbour_stale_s: must be at least timing.period_s (0.05 < 0.1)"),
    (BASE + F2.replace('neighbours = ["f1"]', 'neighbours = ["f3"]') + F2.replace(
        'id = "f2"', 'id = "f3"').replace("sysid = 3", "sysid = 4").replace(
        "5780", "5790").replace('neighbours = ["f1"]', 'neighbours = ["f2"]'),
     "agents[2].neighbours: 'f2' has no path to the leader 'leader' (it listens to f3"),
    (BASE + F2.replace('neighbours = ["f1"]\n', ""),
     "agents[2].neighbours: 'f2' has no path to the leader 'leader' (it listens to no one"),
    (BASE + F2.replace('neighbours = ["f1"]\n', "") + """
[topology]
kind = "switching"
[[topology.phases]]
dwell_s = 0.5
edges = [["f1", "leader"]]
""", "topology.phases: 'f2' has no path to the leader 'leader' in any phase"),
    (BASE.replace("tcp:127.0.0.1:5770", "tcp:localhost:5760"),
     "agents[1].mavlink: 'tcp:localhost:5760' is the MAVLink endpoint of 'leader' too "
     "(agents[0].mavlink = 'tcp:127.0.0.1:5760')"),
    (BASE.replace("tcp:127.0.0.1:5770", "TCP:127.0.0.1:5760"), "agents[1].mavlink:"),
    (BASE.replace("tcp:127.0.0.1:5760", "udpin:0.0.0.0:14550").replace(
        "tcp:127.0.0.1:5770", "udp:127.0.0.1:14550"), "agents[1].mavlink:"),
    (BASE.replace('sysid = 1\n', 'sysid = 1\nzenoh_listen = ["tcp/127.0.0.1:7450"]\n').replace(
        'sysid = 2\n', 'sysid = 2\nzenoh_listen = ["tcp/localhost:7450"]\n'),
     "agents[1].zenoh_listen: 'tcp/localhost:7450' is a listen endpoint of 'leader' too"),
    (BASE.replace('sysid = 1\n', 'sysid = 1\nzenoh_listen = ["tcp/0.0.0.0:7450"]\n').replace(
        'sysid = 2\n', 'sysid = 2\nzenoh_listen = ["udp/127.0.0.1:7451", '
        '"tcp/127.0.0.1:7450"]\n'), "agents[1].zenoh_listen: 'tcp/127.0.0.1:7450'"),
    (BASE + F2.replace("offset_m = -1.0", "offset_m = -2.0"),
     "agents[2].offset_m: the formation altitude limits.start_altitude_m + agents[2].offset_m "
     "= 2 + -2 = 0 m is below limits.min_altitude_m (0.5..30 m)"),
    (BASE + F2.replace("offset_m = -1.0", "offset_m = -2.5"),
     "agents[2].offset_m: the formation altitude limits.start_altitude_m + agents[2].offset_m "
     "= 2 + -2.5 = -0.5 m is below the ground"),
    (BASE.replace("[swarm]", "[limits]\nmax_altitude_m = 3.5\n[swarm]"),
     "agents[1].offset_m: the formation altitude leader_profile.high_m + agents[1].offset_m "
     "= 3 + 1 = 4 m is above limits.max_altitude_m"),
    (BASE.replace("[swarm]", "[limits]\nmin_altitude_m = 5.0\nmax_altitude_m = 5.0\n[swarm]"),
     "limits.min_altitude_m: must be below limits.max_altitude_m (5.0 >= 5.0)"),
    (BASE.replace("[swarm]", "[limits]\nmin_altitude_m = 8.0\nmax_altitude_m = 6.0\n[swarm]"),
     "limits.min_altitude_m: must be below limits.max_altitude_m (8.0 >= 6.0)"),
])  # fmt: skip
def test_an_unflyable_config_is_a_one_line_error_naming_its_keys(tmp_path, text, message):
    with pytest.raises(ConfigError) as e:
        parse_text(tmp_path, text)
    assert message in str(e.value)
    assert "\n" not in str(e.value)


def test_what_can_share_an_endpoint_still_parses(tmp_path):
    """Serial devices are per host (the fleet file gives every companion computer the same
    UART); ``:0`` zenoh ports are picked by the system; a follower may reach the leader
    through another follower; distinct ports on one host are distinct."""
    text = (BASE.replace("tcp:127.0.0.1:5760", "/dev/ttyAMA0,921600")
            .replace("tcp:127.0.0.1:5770", "/dev/ttyAMA0,921600")
            .replace('sysid = 1\n', 'sysid = 1\nzenoh_listen = ["tcp/127.0.0.1:0"]\n')
            .replace('sysid = 2\n', 'sysid = 2\nzenoh_listen = ["tcp/127.0.0.1:0"]\n'))
    c = parse_text(tmp_path, text + F2.replace("tcp:127.0.0.1:5780", "udpin:0.0.0.0:14550"))
    assert [a.id for a in c.agents] == ["leader", "f1", "f2"]
    same = BASE.replace("[swarm]", "[timing]\nperiod_s = 0.5\nneighbour_stale_s = 0.5\n[swarm]")
    assert parse_text(tmp_path, same).timing.neighbour_stale_s == 0.5


def test_every_example_config_is_flyable():
    root = EXAMPLE.parent
    for name in ("swarm.toml", "swarm-fleet.toml"):
        c = config.load(root / name)
        assert c.leader.id == "leader"


@pytest.mark.parametrize("drones", [2, 3, 4, 7, 12, 40])
@pytest.mark.parametrize("period_s", [0.005, 0.05, 0.25, 0.5, 1.0])
def test_every_demo_config_is_flyable(tmp_path, drones, period_s):
    """``swarm demo`` allows any --drones >= 2 and --period-s in [0.005, 1.0]."""
    from swarm_service.ops.demo import demo_config

    p = tmp_path / "s.toml"
    p.write_text(demo_config(drones, 20000, list(range(31001, 31001 + drones)), tmp_path,
                             "rls", period_s))
    c = config.load(p)
    assert len(c.agents) == drones and c.timing.neighbour_stale_s >= 2 * period_s - 1e-12


def test_a_period_override_longer_than_the_neighbour_staleness_is_refused(capsys):
    from swarm_service import cli

    rc = cli.main(["agent", "--config", str(EXAMPLE), "--id", "f1", "--period-s", "0.8"])
    err = capsys.readouterr().err
    assert rc == 2 and "--period-s: must be at most timing.neighbour_stale_s (0.8 > 0.5)" in err


@pytest.mark.parametrize("listen", ["tcp/127.0.0.1:\u00b2", "tcp/127.0.0.1:" + "9" * 5000,
                                    "no-slash", "tcp/[::1", "tcp/:", "/x:1"])
def test_odd_listen_endpoints_never_crash_the_duplicate_check(tmp_path, listen):
    text = BASE.replace('sysid = 1\n', f'sysid = 1\nzenoh_listen = ["{listen}"]\n').replace(
        'sysid = 2\n', f'sysid = 2\nzenoh_listen = ["{listen}"]\n')
    try:  # a clear duplicate error, or left for the bus to report: never another exception
        parse_text(tmp_path, text)
    except ConfigError as e:
        assert "agents[1].zenoh_listen:" in str(e)


# ------------------------------------------------------------------ #15.4/5: one schema


def test_every_default_and_bound_lives_on_the_dataclass_field():
    """The parser reads every section field from its metadata: a missing table gives the
    dataclass defaults, and a key's bounds in an error are the field's."""
    import dataclasses

    c = config.parse(config.tomllib.loads(BASE))
    for section in ("timing", "failsafe", "learner", "estimator", "limits", "zenoh", "mavlink",
                    "leader_profile"):
        value = getattr(c, section)
        assert value == type(value)(), section
        for f in dataclasses.fields(value):
            assert "kind" in f.metadata, (section, f.name)


def test_the_learner_kinds_come_from_the_registry():
    from swarm_service import cli
    from swarm_service.agent.learners import KINDS, LEARNERS

    assert tuple(LEARNERS) == KINDS and KINDS[0] == config.LearnerConfig().kind
    with pytest.raises(ConfigError) as e:
        config.parse(config.tomllib.loads(BASE + '[learner]\nkind = "nope"\n'))
    assert str(e.value).startswith("learner.kind: expected one of " + ", ".join(map(repr, KINDS)))
    sub = next(a for a in cli._build_parser()._actions if a.dest == "cmd")
    for cmd in ("agent", "demo"):
        learner = next(a for a in sub.choices[cmd]._actions if a.dest == "learner")
        assert tuple(learner.choices) == KINDS


@pytest.mark.parametrize(("overrides", "message"), [
    ([("timing.period_s", 2.0, "--period-s")],
     "--period-s: expected a number in [0.005, 1.0], found 2.0"),
    ([("timing.period_s", float("nan"), "--period-s")], "--period-s: expected a finite number"),
    ([("learner.inject_delay_ms", -1.0, "--inject-learner-delay-ms")],
     "--inject-learner-delay-ms: expected a number in [0.0, 60000.0], found -1.0"),
    ([("learner.kind", "nope", "--learner")], "--learner: expected one of 'rls'"),
    ([("timing.neighbour_stale_s", 0.01, "--stale")],
     "--stale: must be at least timing.period_s (0.01 < 0.05)"),
    ([("agent.mavlink", "tcp:127.0.0.1:5760", "--mavlink")],
     "agents[1].mavlink: 'tcp:127.0.0.1:5760' is the MAVLink endpoint of 'leader' too"),
])
def test_overrides_go_through_the_files_checks_and_name_the_flag(overrides, message):
    c = config.parse(config.tomllib.loads(BASE))
    with pytest.raises(ConfigError) as e:
        config.with_overrides(c, [config.Override(*o) for o in overrides], agent_id="f1")
    assert message in str(e.value)


def test_valid_overrides_are_applied_as_the_file_would_hold_them():
    c = config.parse(config.tomllib.loads(BASE))
    c2 = config.with_overrides(c, [
        config.Override("timing.period_s", 0.1, "--period-s"),
        config.Override("learner.kind", "fixed", "--learner"),
        config.Override("agent.zenoh_listen", ["tcp/127.0.0.1:7001"], "--zenoh-listen"),
    ], agent_id="f1")
    assert c2.timing.period_s == 0.1 and c2.learner.kind == "fixed"
    assert c2.agent("f1").zenoh_listen == ("tcp/127.0.0.1:7001",)
    assert c2.agent("leader") == c.agent("leader")
