"""The distribution: SPDX license and its file, ``swarm --version``, an sdist that builds
without deprecation warnings and carries the tests; ``state_dir`` beside the config file."""

import subprocess
import sys
import tarfile
import tomllib
from pathlib import Path

import pytest

from swarm_service import config

ROOT = Path(__file__).resolve().parents[2]


def test_the_license_is_an_spdx_expression_with_its_file():
    meta = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    assert meta["license"] == "MIT"
    assert meta["license-files"] == ["LICENSE"]
    assert (ROOT / "LICENSE").read_text().startswith("MIT License")


def test_swarm_version_prints_the_installed_version():
    from importlib.metadata import version

    r = subprocess.run([sys.executable, "-m", "swarm_service.cli", "--version"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0
    assert r.stdout.strip() == f"swarm {version('swarm-service')}"


@pytest.mark.slow
def test_the_sdist_builds_without_warnings_and_contains_the_tests(tmp_path):
    # setuptools' own PEP 517 hook, in a child, on a copy-free tree: no network, no isolation
    # (a license table is a SetuptoolsDeprecationWarning: "builds will stop after 2027-02-18")
    code = ("import sys, warnings, setuptools.build_meta as b; "
            "from setuptools.warnings import SetuptoolsDeprecationWarning as D; "
            "warnings.simplefilter('error', D); print(b.build_sdist(sys.argv[1]))")
    r = subprocess.run([sys.executable, "-c", code, str(tmp_path)], cwd=ROOT,
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    name = r.stdout.strip().splitlines()[-1]
    with tarfile.open(tmp_path / name) as tar:
        members = {m.split("/", 1)[1] for m in tar.getnames() if "/" in m}
    for want in ("LICENSE", "README.md", "pyproject.toml", "swarm_service/cli.py",
                 "sitl_mock/__init__.py", "tests/conftest.py", "tests/ops/test_ops_land.py",
                 "tests/unit/test_packaging.py", "deploy/grafana-dashboard.json"):
        assert want in members, want
    assert not any("__pycache__" in m or m.endswith(".pyc") for m in members)
    assert not any(m.startswith((".venv/", "runs/", "state/")) for m in members)


def test_a_relative_state_dir_is_beside_the_config_file_whatever_the_working_dir(
        tmp_path, monkeypatch):
    src = (ROOT / "deploy" / "swarm.toml").read_text()
    assert 'state_dir = "state"' in src
    (tmp_path / "etc").mkdir()
    (tmp_path / "etc" / "swarm.toml").write_text(src)
    monkeypatch.chdir(tmp_path)
    cfg = config.load("etc/swarm.toml")
    assert cfg.state_dir == str(tmp_path / "etc" / "state")
    absolute = src.replace('state_dir = "state"', f'state_dir = "{tmp_path / "var"}"')
    (tmp_path / "etc" / "abs.toml").write_text(absolute)
    assert config.load(tmp_path / "etc" / "abs.toml").state_dir == str(tmp_path / "var")


def test_state_is_git_ignored():
    assert "state/" in (ROOT / ".gitignore").read_text().split()
