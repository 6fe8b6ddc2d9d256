"""``[mavlink]`` signing keys in the swarm config and the agent's signing set-up."""

from pathlib import Path

import pytest

from swarm_service import config
from swarm_service.agent.runner import signing_config
from swarm_service.errors import ConfigError
from swarm_service.mavlink.errors import SigningError

KEY = bytes(range(7, 39))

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
{agent_extra}
"""


def parse(tmp_path: Path, mavlink: str = "", agent_extra: str = "") -> config.SwarmConfig:
    p = tmp_path / "s.toml"
    p.write_text(BASE.format(mavlink=mavlink, agent_extra=agent_extra))
    return config.load(p)


def key_file(tmp_path: Path, name: str = "swarm.key", mode: int = 0o600) -> Path:
    p = tmp_path / name
    p.write_text(KEY.hex() + "\n")
    p.chmod(mode)
    return p


def test_signing_is_off_by_default_and_the_agent_builds_no_signing(tmp_path: Path) -> None:
    c = parse(tmp_path)
    assert c.mavlink.signing_key_file is None and c.mavlink.signing_link_id == 0
    assert signing_config(c, c.leader, tmp_path / "state" / "leader") is None


def test_mavlink_section_and_per_agent_key_file(tmp_path: Path) -> None:
    shared, own = key_file(tmp_path), key_file(tmp_path, "leader.key")
    c = parse(tmp_path, f'[mavlink]\nsigning_key_file = "{shared}"\nsigning_link_id = 3\n')
    assert c.mavlink.signing_key_file == str(shared)
    state = tmp_path / "state" / "leader"
    s = signing_config(c, c.leader, state)
    assert s.key.secret == KEY and s.link_id == 3 and s.require_signed_telemetry
    assert s.timestamp_store.path == state / "signing_timestamp"
    own.write_bytes(bytes(32))
    c2 = parse(tmp_path, f'[mavlink]\nsigning_key_file = "{shared}"\n',
               f'signing_key_file = "{own}"')
    assert c2.leader.signing_key_file == str(own)
    assert signing_config(c2, c2.leader, state).key.secret == bytes(32)  # the agent's own wins
    assert KEY.hex() not in repr(s)


@pytest.mark.parametrize(("mavlink", "message"), [
    ("[mavlink]\nsigning_link_id = 256", "mavlink.signing_link_id: expected a number in"),
    ("[mavlink]\nsigning_key = 'abc'", "mavlink.signing_key: unknown key"),
    ("[mavlink]\nrequire_signed_telemetry = 1", "mavlink.require_signed_telemetry: expected"),
    ("[mavlink]\nsigning_key_file = ''", "mavlink.signing_key_file: expected a non-empty"),
])
def test_bad_mavlink_keys_are_errors_that_name_them(tmp_path: Path, mavlink: str,
                                                    message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        parse(tmp_path, mavlink)


def test_unusable_key_or_timestamp_files_stop_the_agent_at_start_with_the_file_named(
        tmp_path: Path) -> None:
    state = tmp_path / "state" / "leader"
    shared = key_file(tmp_path, mode=0o644)
    c = parse(tmp_path, f'[mavlink]\nsigning_key_file = "{shared}"\n')
    with pytest.raises(SigningError, match=r"swarm\.key.*chmod 600"):
        signing_config(c, c.leader, state)
    shared.chmod(0o600)
    state.mkdir(parents=True)
    (state / "signing_timestamp").write_text("not a number\n")
    with pytest.raises(SigningError, match="signing_timestamp"):
        signing_config(c, c.leader, state)


def test_id_in_the_key_file_path_gives_each_vehicle_its_own_key(tmp_path: Path) -> None:
    key_file(tmp_path, "leader.key")
    c = parse(tmp_path, f'[mavlink]\nsigning_key_file = "{tmp_path}/{{id}}.key"\n')
    assert signing_config(c, c.leader, tmp_path / "state").key.secret == KEY
