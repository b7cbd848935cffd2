"""Shared pieces of the a1m8 integration tests: start `lasernav a1m8-emulator`, read its port line."""

from __future__ import annotations

import re

import pytest

from tests.conftest import start_process
from tests.helpers import wait_for


def emulator_port(proc, pattern: str = r"^(/dev/pts/\d+|/\S+|socket://\S+)$") -> str:
    """The port line the emulator prints on stdout."""
    def found():
        for line in proc.log().splitlines():
            m = re.match(pattern, line.strip())
            if m:
                return m.group(1)
        assert proc.alive(), f"emulator exited:\n{proc.log()}"
        return None
    return wait_for(found, 15.0, what="the emulator's port line")


@pytest.fixture
def emulators(log_dir):
    """start(*args) runs `lasernav a1m8-emulator ARGS`; every one is SIGTERMed (and must exit 0) at teardown."""
    procs = []

    def start(*args: str):
        proc = start_process("a1m8-emulator", ["a1m8-emulator", *args], log_dir)
        procs.append(proc)
        return proc

    yield start
    for proc in procs:
        assert proc.stop() == 0, f"emulator did not exit cleanly on SIGTERM:\n{proc.log()[-2000:]}"
