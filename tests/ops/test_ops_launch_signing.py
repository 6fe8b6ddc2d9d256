"""``swarm launch --with-mock``: the one sitl-mock it starts serves every agent and gets the
swarm's signing key file."""

import pytest

from swarm_service import config
from swarm_service.errors import ConfigError
from swarm_service.ops.demo import mock_layout, mock_signing_args

BASE = """
version = 1
[swarm]
name = "t"
{mavlink}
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
neighbours = ["leader"]
{f1}
"""


def cfg(mavlink: str = "", f1: str = "") -> config.SwarmConfig:
    import tomllib

    return config.parse(tomllib.loads(BASE.format(mavlink=mavlink, f1=f1)))


def test_no_signing_no_mock_arguments() -> None:
    assert mock_signing_args(cfg()) == []


def test_the_shared_key_file_goes_to_the_mock() -> None:
    c = cfg('[mavlink]\nsigning_key_file = "keys/swarm.key"')
    assert mock_signing_args(c) == ["--signing-key-file", "keys/swarm.key"]
    same = cfg('[mavlink]\nsigning_key_file = "k"', 'signing_key_file = "k"')
    assert mock_signing_args(same) == ["--signing-key-file", "k"]


def test_different_keys_per_agent_cannot_share_one_mock() -> None:
    with pytest.raises(ConfigError, match="one key for all"):
        mock_signing_args(cfg('[mavlink]\nsigning_key_file = "a"', 'signing_key_file = "b"'))
    with pytest.raises(ConfigError, match="one key for all"):
        mock_signing_args(cfg('[mavlink]\nsigning_key_file = "keys/{id}.key"'))
    with pytest.raises(ConfigError, match="some none"):
        mock_signing_args(cfg("", 'signing_key_file = "b"'))


def test_one_mock_serves_agents_on_ports_ten_apart_with_consecutive_sysids() -> None:
    assert mock_layout(cfg()) == (2, 5760, 1)


@pytest.mark.parametrize(
    ("old", "new", "fragment"),
    [
        ('mavlink = "tcp:127.0.0.1:5770"', 'mavlink = "udpin:0.0.0.0:14550"', "tcp:127.0.0.1"),
        ('mavlink = "tcp:127.0.0.1:5770"', 'mavlink = "tcp:127.0.0.1:5780"', "BASE+10*i"),
        ("sysid = 2", "sysid = 3", "sysids consecutive"),
    ],
)
def test_agents_one_mock_cannot_serve_are_refused(old: str, new: str, fragment: str) -> None:
    import tomllib

    text = BASE.format(mavlink="", f1="").replace(old, new)
    with pytest.raises(ConfigError, match=fragment.replace("+", r"\+").replace("*", r"\*")):
        mock_layout(config.parse(tomllib.loads(text)))
