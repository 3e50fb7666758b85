"""STACKRL_TEST_CPU_LOG (tests/conftest.py) and its reader, benchmarks/suite_cpu.py."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_the_log_has_a_line_per_test_and_the_reader_sums_it(tmp_path, load_benchmark):
    # A two-test file run with this suite's conftest as a plugin (the hook is set up when the
    # conftest is imported with the variable set, so it takes a process of its own).
    (tmp_path / "test_two.py").write_text("def test_a():\n    pass\n\n\ndef test_b():\n    pass\n")
    log = tmp_path / "cpu.log"
    env = {**os.environ, "STACKRL_TEST_CPU_LOG": str(log), "PYTHONPATH": str(ROOT)}
    env.pop("PYTEST_XDIST_WORKER", None)  # set when this suite runs on pytest-xdist
    cmd = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-p", "tests.conftest"]
    subprocess.run(
        [*cmd, str(tmp_path / "test_two.py")],
        cwd=tmp_path,
        env=env,
        check=True,
        capture_output=True,
        timeout=300,
    )
    suite_cpu = load_benchmark("suite_cpu")
    rows = suite_cpu.read(str(log))
    assert [r[4].rsplit("::", 1)[1] for r in rows] == ["test_a", "test_b"]
    assert all(r[0] >= 0.0 and r[2] >= r[1] and r[3] == "main" for r in rows)
    # Two rows by hand: the cases of one function are summed.
    end = rows[-1][2]
    with open(log, "a") as f:
        f.write(f"2.50\t{end}\t{end + 3}\tgw0\ttests/a.py::test_x[1]\n")
        f.write(f"1.50\t{end}\t{end + 1}\tgw0\ttests/a.py::test_x[2]\n")
    text = suite_cpu.summary(suite_cpu.read(str(log)))
    assert text.startswith("4 tests")
    (line,) = [ln for ln in text.splitlines() if ln.endswith("  tests/a.py::test_x")]
    assert line.split()[0] == "4.0" and line.split()[2] == "2"
    assert suite_cpu.main([str(log)]) == 0


def test_the_reader_refuses_a_malformed_log(tmp_path, capsys, load_benchmark):
    bad = tmp_path / "bad.log"
    bad.write_text("1.0\tgw0\n")
    suite_cpu = load_benchmark("suite_cpu")
    assert suite_cpu.main([str(bad)]) == 2
    assert "bad.log:1 has 2 fields, expected 5" in capsys.readouterr().err
    bad.write_text("x\t1\t2\tgw0\ttests/a.py::test_x\n")
    assert suite_cpu.main([str(bad)]) == 2
    assert "bad.log:1: cpu, start and end must be numbers" in capsys.readouterr().err
    assert suite_cpu.main([str(tmp_path / "missing.log")]) == 2
    with pytest.raises(SystemExit):
        suite_cpu.main([str(bad), "--top", "0"])


def test_write_slow_lists_the_tests_at_or_above_the_threshold_and_conftest_marks_them(
    tmp_path, load_benchmark
):
    log = tmp_path / "cpu.log"
    log.write_text(
        "2.00\t1\t3\tgw0\ttests/a.py::test_x[1]\n"
        "1.49\t1\t2\tgw0\ttests/a.py::test_x[2]\n"
        "1.50\t1\t2\tgw1\ttests/b.py::test_y\n"
    )
    listed = tmp_path / "slow_tests.txt"
    suite_cpu = load_benchmark("suite_cpu")
    assert suite_cpu.main([str(log), "--write-slow", str(listed), "--threshold", "1.5"]) == 0
    lines = [ln for ln in listed.read_text().splitlines() if not ln.startswith("#")]
    assert lines == ["tests/a.py::test_x[1]", "tests/b.py::test_y"]
    # The committed list is read by this suite's conftest: its tests carry the slow marker.
    committed = ROOT / "tests" / "slow_tests.txt"
    names = [ln for ln in committed.read_text().splitlines() if ln and not ln.startswith("#")]
    one = "tests/core/test_leader_direction.py::test_jit_vmap_and_float32"
    assert one in names and all(n.startswith("tests/") and "::" in n for n in names)
    env = {k: v for k, v in os.environ.items() if k != "PYTEST_XDIST_WORKER"}
    cmd = [sys.executable, "-m", "pytest", "--collect-only", "-q", "-o", "addopts=", "-p"]
    cmd += ["no:cacheprovider"]
    for marker, kept in [("slow", True), ("not slow", False)]:
        done = subprocess.run(
            [*cmd, "-m", marker, one],
            cwd=ROOT,
            env=env,
            capture_output=True,
            text=True,
            timeout=300,
        )
        assert (one in done.stdout) == kept, (marker, done.stdout, done.stderr)
