"""``swarm launch --with-mock`` hands the swarm's signing key file to sitl-mock."""

import pytest

from swarm_service import config
from swarm_service.errors import ConfigError
from swarm_service.ops.demo import mock_signing_args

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
