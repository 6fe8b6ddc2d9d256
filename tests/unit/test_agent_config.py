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
