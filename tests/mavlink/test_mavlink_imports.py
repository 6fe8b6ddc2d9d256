"""Importing does nothing: no pymavlink for the pure modules, no env or dialect changes."""

from __future__ import annotations

import subprocess
import sys


def _run(code: str) -> None:
    result = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=False
    )
    assert result.returncode == 0, result.stderr


def test_pure_modules_do_not_load_pymavlink() -> None:
    _run(
        "import sys\n"
        "import swarm_service, swarm_service.mavlink\n"
        "import swarm_service.mavlink.endpoints, swarm_service.mavlink.setpoints\n"
        "import swarm_service.mavlink.telemetry, swarm_service.mavlink.commands\n"
        "import swarm_service.mavlink.errors\n"
        "assert not any(m.startswith('pymavlink') for m in sys.modules), sorted(sys.modules)\n"
    )


def test_link_import_uses_the_explicit_dialect_and_leaves_the_environment_alone() -> None:
    _run(
        "import os, sys\n"
        "before = dict(os.environ)\n"
        "import swarm_service.mavlink.link, swarm_service.mavlink.signing\n"
        "assert dict(os.environ) == before\n"
        "assert 'pymavlink.mavutil' not in sys.modules\n"
        "assert 'pymavlink.dialects.v20.ardupilotmega' in sys.modules\n"
    )
