"""Fixtures shared by every test folder: a small real filesystem for disk faults; and the
property tests' profile.

Hypothesis draws its examples from a fixed seed by default (``derandomize``): the suite gives
the same verdict on every run, and a property that fails does so for everyone (CI once drew a
slow plant that the learner test had not met before).  ``HYPOTHESIS_PROFILE=explore`` draws
fresh examples, to look for new counterexamples on purpose; add what it finds as an
``@example``.
"""

from __future__ import annotations

import contextlib
import errno
import os
import shutil
import subprocess
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
from hypothesis import settings

settings.register_profile("repeatable", derandomize=True)
settings.register_profile("explore", derandomize=False)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "repeatable"))


class SmallDisk:
    """A private tmpfs of ``size_kib`` KiB mounted at ``path``: fill it up, free it, make it
    read-only and writable again.  Needs root and ``mount`` (the fixture skips otherwise)."""

    def __init__(self, path: Path, size_kib: int) -> None:
        self.path = path
        self.size_kib = size_kib
        self.filler = path / ".filler"

    def fill(self, leave_bytes: int = 0) -> None:
        """Write a filler file until the filesystem is full (``ENOSPC``), then give back
        ``leave_bytes`` (rounded up to whole 4 KiB pages by tmpfs)."""
        block = b"\0" * 4096
        fd = os.open(self.filler, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o600)
        try:
            while True:
                try:
                    if os.write(fd, block) == 0:
                        break
                except OSError as e:
                    if e.errno != errno.ENOSPC:
                        raise
                    break
        finally:
            os.close(fd)
        if leave_bytes:
            size = self.filler.stat().st_size
            os.truncate(self.filler, max(0, size - leave_bytes))

    def free(self) -> None:
        """Remove the filler: the filesystem has room again."""
        self.filler.unlink(missing_ok=True)

    def read_only(self, on: bool = True) -> None:
        """Remount read-only (every write fails with ``EROFS``) or writable again.  A
        read-only remount fails while a file on it is open for writing."""
        subprocess.run(["mount", "-o", f"remount,{'ro' if on else 'rw'}", str(self.path)],
                       check=True, capture_output=True, timeout=30)


def _mount(d: Path, size_kib: int) -> None:
    if os.geteuid() != 0 or shutil.which("mount") is None:
        pytest.skip("a real full disk needs a small tmpfs, i.e. root and mount(8); the same "
                    "fault is still tested with an injected OSError (the _injected twins)")
    d.mkdir(parents=True)
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size_kib}k,mode=0755", "tmpfs",
                        str(d)], capture_output=True, timeout=30)
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here ({r.stderr.decode(errors='replace').strip()}); "
                    "the same fault is still tested with an injected OSError (the _injected twins)")


def _unmount(d: Path) -> None:
    if subprocess.run(["umount", str(d)], capture_output=True, timeout=30).returncode:
        with contextlib.suppress(subprocess.SubprocessError):
            subprocess.run(["umount", "-l", str(d)], capture_output=True, timeout=30)


@pytest.fixture
def small_disk(tmp_path: Path) -> Iterator[SmallDisk]:
    """A 256 KiB tmpfs under ``tmp_path`` (skips cleanly without root or ``mount``); always
    unmounted afterwards (lazily if something still holds it)."""
    d = tmp_path / "disk"
    _mount(d, 256)
    try:
        yield SmallDisk(d, 256)
    finally:
        _unmount(d)


@pytest.fixture
def disk_of(tmp_path: Path) -> Iterator[Callable[[int], SmallDisk]]:
    """``disk_of(size_kib)`` mounts a tmpfs of that size under ``tmp_path`` (skips cleanly
    without root or ``mount``); every one is unmounted afterwards.  Request it *before*
    fixtures that start processes writing to it, so that those stop first."""
    mounted: list[Path] = []

    def make(size_kib: int) -> SmallDisk:
        d = tmp_path / f"disk{len(mounted)}"
        _mount(d, size_kib)
        mounted.append(d)
        return SmallDisk(d, size_kib)

    try:
        yield make
    finally:
        for d in mounted:
            _unmount(d)
