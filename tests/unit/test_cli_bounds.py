"""Every ``swarm`` flag with a bound is checked by the parser: one line naming the flag and
the reason, exit status 2, no traceback."""

import random
import subprocess
import sys

import pytest
from hypothesis import given
from hypothesis import strategies as st

from swarm_service import cli, config
from swarm_service.ops.demo import MAX_DRONES, demo_config, drones_note, pick_ports


def parse_error(argv, capsys):
    with pytest.raises(SystemExit) as e:
        cli.main(argv)
    err = capsys.readouterr().err
    assert e.value.code == 2
    return err


def test_a_thousand_drones_is_one_line_and_exit_2_from_a_real_process():
    r = subprocess.run([sys.executable, "-m", "swarm_service.cli", "demo", "--drones", "1000"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    assert r.stdout == ""
    lines = r.stderr.splitlines()
    assert len(lines) == 1, r.stderr
    assert lines[0].startswith("swarm demo: error: argument --drones:")
    assert "[2, 255]" in lines[0] and "SYSID" in lines[0] and "1000" in lines[0]


@pytest.mark.parametrize("argv, words", [
    (["demo", "--drones", "300"], ("--drones", "SYSID", "300")),
    (["demo", "--drones", "1"], ("--drones", "[2, 255]")),
    (["demo", "--duration", "nan"], ("--duration", "> 0")),
    (["demo", "--duration", "-5"], ("--duration", "> 0")),
    (["demo", "--seed", "-1"], ("--seed", "numpy")),
    (["reproduce", "--seed", "99999999999"], ("--seed",)),
    (["land", "--config", "x.toml", "--timeout-s", "inf"], ("--timeout-s",)),
    (["land", "--config", "x.toml", "--discover-s", "0"], ("--discover-s",)),
])
def test_out_of_bound_flags_are_named_with_the_reason(argv, words, capsys):
    err = parse_error(argv, capsys)
    assert len(err.splitlines()) == 1 and "Traceback" not in err
    for w in words:
        assert w in err


def test_the_largest_demo_swarm_is_a_valid_config(tmp_path):
    base, zp = pick_ports(MAX_DRONES, MAX_DRONES, random.Random(3))
    path = tmp_path / "swarm.toml"
    path.write_text(demo_config(MAX_DRONES, base, zp, tmp_path / "state", "rls", 0.05))
    cfg = config.load(path)
    assert max(a.sysid for a in cfg.agents) == 255
    assert len({a.mavlink for a in cfg.agents}) == MAX_DRONES


def test_a_swarm_beyond_the_machine_gets_a_note_and_a_small_one_does_not():
    assert drones_note(3, 2) is None
    note = drones_note(100, 2)
    assert note is not None and "real time" in note and "100 drones on 2 CPU" in note


@given(flag=st.sampled_from(["--drones", "--duration", "--seed", "--period-s"]),
       value=st.text(min_size=1, max_size=12).filter(lambda s: not s.startswith("-")))
def test_no_value_of_a_demo_flag_makes_the_parser_raise(flag, value):
    try:
        cli._build_parser().parse_args(["demo", flag, value])
    except SystemExit as e:
        assert e.code == 2
