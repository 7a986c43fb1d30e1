"""The test suite's own configuration: what ``pyproject.toml``'s pytest options do to a crash and to a
failure.

A worker process that dies of a fatal signal (a segmentation fault inside a compiled library) takes
its test with it; the suite runs such a test once more in a fresh worker.  Nothing else is rerun: a
failing assertion or an error fails at once, and a test that crashes twice fails.  Checked here on
three throwaway tests run by a pytest subprocess with exactly the project's options and ``-n 2``.
"""

import pathlib
import re
import subprocess
import sys
import textwrap
import tomllib

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]

THROWAWAY = '''
import ctypes
import pathlib
import time

MARKER = pathlib.Path(__file__).with_name("crashed_once")


def test_crashes_once():
    if not MARKER.exists():
        MARKER.write_text("the first run crashed")
        time.sleep(1)  # let the rerun plugin's bookkeeping of the running test reach the controller
        ctypes.string_at(0)  # reads address 0: SIGSEGV


def test_crashes_always():
    time.sleep(1)
    ctypes.string_at(0)


def test_fails():
    assert 1 == 2


def test_errors():
    raise RuntimeError("not a crash")
'''


def test_only_a_crashed_test_is_run_again(tmp_path):
    pytest.importorskip("xdist")
    pytest.importorskip("pytest_rerunfailures")
    addopts = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["pytest"]["ini_options"]["addopts"]
    assert "--reruns" in addopts
    (tmp_path / "pytest.ini").write_text(f"[pytest]\naddopts = {addopts}\n")
    (tmp_path / "test_throwaway.py").write_text(textwrap.dedent(THROWAWAY))
    proc = subprocess.run([sys.executable, "-m", "pytest", "-q", "-n", "2", "-p", "no:cacheprovider",
                           "-c", str(tmp_path / "pytest.ini"), "--rootdir", str(tmp_path), str(tmp_path)],
                          capture_output=True, text=True, timeout=300, cwd=tmp_path)
    # (the report is shown with xdist's crash phrase altered, so a failure here is not itself rerun)
    out = proc.stdout
    report = (out + proc.stderr).replace("crashed while running", "crashed, while running")
    assert proc.returncode == 1, report
    reruns = set(re.findall(r"^RERUN \S*::(\w+)", out, re.M))
    failed = set(re.findall(r"^FAILED \S*::(\w+)", out, re.M))
    assert reruns == {"test_crashes_once", "test_crashes_always"}, report
    assert failed == {"test_crashes_always", "test_fails", "test_errors"}, report
    assert re.search(r"3 failed, 1 passed, 2 rerun", out), report
