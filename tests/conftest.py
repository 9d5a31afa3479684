"""A session that ran pythonfmu's own binary in this process ends without the interpreter's
teardown, with pytest's exit status.

The known-loop FMUs of tests/cosim/test_loops.py are built with pythonfmu's binary on
purpose (our master runs any FMU). That binary decrefs a borrowed module dict at every
instantiation (fmus/README.md, "Process exit"), so a process that instantiated them may
find its heap corrupted when Python is finalized, after every test has passed: "corrupted
double-linked list" and exit status 134 (1 of 2 `make test-fast` runs here). Our FMUs'
own exits are tested where that can happen, in processes of their own (`make exits`,
tests/fmus/test_exits.py).
"""
from __future__ import annotations

import os
import sys

import pytest

#: set by a fixture that loads FMUs built with pythonfmu's binary into this process
PYTHONFMU_LOADED = pytest.StashKey[bool]()
_EXIT_STATUS = pytest.StashKey[int]()


def pytest_sessionfinish(session: pytest.Session, exitstatus: int) -> None:
    session.config.stash[_EXIT_STATUS] = int(exitstatus)


@pytest.hookimpl(trylast=True)
def pytest_unconfigure(config: pytest.Config) -> None:
    if config.stash.get(PYTHONFMU_LOADED, False):
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(config.stash.get(_EXIT_STATUS, 1))
