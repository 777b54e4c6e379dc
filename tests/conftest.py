"""Shared fixtures: the repo root, the project's shared folder, Tachyon's examples and binary.

Also prints each test file's total time at the end of the run, so CI logs show what each
group of tests costs.
"""
from __future__ import annotations

import shutil
import time
from collections import defaultdict
from pathlib import Path

import pytest

# Dr.Jit loads its libLLVM as soon as drjit is imported (mitsuba imports it), and test
# modules import mitsuba at collection: the package's guard must choose first, or on a
# machine whose only libLLVM is 15 (or whose DRJIT_LIBLLVM_PATH names it) Dr.Jit takes 15
# and the suite stops at collection (.ci/only-llvm15 reproduces that machine).
try:
    from tachyon2mi.llvm import LLVMError, ensure_llvm
    ensure_llvm()
except LLVMError as _e:          # none usable: the tests that render fail with this reason
    print(f"conftest: {_e.message}")

REPO_ROOT = Path(__file__).resolve().parent.parent
EXAMPLES = Path("/usr/share/doc/tachyon/examples/scenes")


def shared_dir() -> Path:
    """``../shared`` next to the repo (the spec and corpus), or skip the calling test."""
    d = REPO_ROOT.parent / "shared"
    if not d.is_dir():
        pytest.skip(f"{d} not found: corpus tests need the project's shared folder")
    return d


@pytest.fixture(scope="session")
def repo_root() -> Path:
    return REPO_ROOT


@pytest.fixture(scope="session")
def examples_dir() -> Path:
    """Tachyon's example scenes (Debian package tachyon-doc)."""
    if not EXAMPLES.is_dir():
        pytest.skip(f"{EXAMPLES} not found: install tachyon-doc for the example scenes")
    return EXAMPLES


@pytest.fixture(scope="session")
def tachyon_nox() -> str:
    """Path of the reference renderer (Debian package tachyon-bin-nox)."""
    exe = shutil.which("tachyon-nox")
    if exe is None:
        pytest.skip("tachyon-nox not on PATH: install tachyon-bin-nox for reference renders")
    return exe


# --------------------------------------------------------------------------- per-file timing

_file_times: dict = defaultdict(float)


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    t0 = time.perf_counter()
    yield
    _file_times[item.location[0]] += time.perf_counter() - t0


def pytest_terminal_summary(terminalreporter, exitstatus, config):
    if not _file_times:
        return
    terminalreporter.section("time per test file")
    for name, secs in sorted(_file_times.items(), key=lambda kv: -kv[1]):
        terminalreporter.write_line(f"{secs:8.2f} s  {name}")
    terminalreporter.write_line(f"{sum(_file_times.values()):8.2f} s  total")


@pytest.fixture(scope="session")
def shared() -> Path:
    """The project's shared folder (fixture form of :func:`shared_dir`)."""
    return shared_dir()
