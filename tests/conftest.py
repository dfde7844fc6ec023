"""Fixtures shared by the test files: file systems that refuse writes."""

from __future__ import annotations

import os
import subprocess

import pytest


@pytest.fixture
def read_only_dir(tmp_path):
    """An empty folder on a read-only file system (a tmpfs mounted read-only as root; a folder
    without write permission otherwise, which a non-root process cannot write either)."""
    folder = tmp_path / "ro"
    folder.mkdir()
    if os.geteuid() != 0:
        folder.chmod(0o555)
        yield folder
        folder.chmod(0o755)
        return
    yield from _tmpfs(folder, "ro,size=1m", "cannot mount a read-only tmpfs here")


@pytest.fixture
def full_disk(tmp_path):
    """An empty folder on a 256 KiB file system (a tmpfs: root only, else the test is skipped),
    too small for a night's outputs."""
    folder = tmp_path / "small"
    folder.mkdir()
    if os.geteuid() != 0:
        pytest.skip("cannot mount a small tmpfs here (needs root)")
    yield from _tmpfs(folder, "size=256k", "cannot mount a small tmpfs here")


def _tmpfs(folder, options: str, why_not: str):
    """A tmpfs mounted with ``options`` on ``folder`` for the test's duration (skipped when it
    cannot be mounted)."""
    if subprocess.run(["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(folder)],
                      capture_output=True).returncode != 0:
        pytest.skip(why_not)
    try:
        yield folder
    finally:
        subprocess.run(["umount", str(folder)], check=True)
