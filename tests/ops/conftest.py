"""Helpers of the ops tests that run real processes: a free loopback port, and stopping a
`swarm launch` whatever state a failed test left it in."""

from __future__ import annotations

import os
import random
import signal
import socket
import subprocess
from collections.abc import Callable

import pytest


def _free_port() -> int:
    rng = random.Random()
    while True:
        p = rng.randrange(20000, 30000)
        with socket.socket() as s:
            try:
                s.bind(("127.0.0.1", p))
            except OSError:
                continue
            return p


def _stop_launch(launch: subprocess.Popen) -> None:
    """SIGTERM (it lands every drone), then up to 120 s; its process group killed after that."""
    if launch.poll() is None:
        launch.send_signal(signal.SIGTERM)
    try:
        launch.wait(120)
    except subprocess.TimeoutExpired:
        os.killpg(launch.pid, signal.SIGKILL)
        launch.wait(10)


@pytest.fixture
def free_port() -> Callable[[], int]:
    return _free_port


@pytest.fixture
def stop_launch() -> Callable[[subprocess.Popen], None]:
    return _stop_launch
