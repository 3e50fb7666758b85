"""Where the test suite's time goes, from the log that STACKRL_TEST_CPU_LOG writes.

    rm -f /tmp/cpu.log && STACKRL_TEST_CPU_LOG=/tmp/cpu.log make test
    .venv/bin/python benchmarks/suite_cpu.py /tmp/cpu.log

Prints the CPU seconds per file and per test function (parametrized cases summed), and per
pytest-xdist worker its busy wall time against its CPU time. CPU time is the suite's cost on
any machine; the wall time a worker spends over its CPU time is waiting (sleeps, I/O, child
processes not waited for, such as Ray's) or sharing a core with the other workers.
"""

from __future__ import annotations

import argparse
import collections
import sys


def read(path: str) -> list[tuple[float, float, float, str, str]]:
    rows = []
    with open(path) as f:
        for number, line in enumerate(f, 1):
            parts = line.rstrip("\n").split("\t")
            where = f"{path}:{number}"
            if len(parts) != 5:
                raise ValueError(
                    f"{where} has {len(parts)} fields, expected 5 "
                    "(cpu, start, end, worker, nodeid, as tests/conftest.py writes them)"
                )
            cpu, start, end, worker, nodeid = parts
            try:
                rows.append((float(cpu), float(start), float(end), worker, nodeid))
            except ValueError:
                raise ValueError(f"{where}: cpu, start and end must be numbers") from None
    if not rows:
        raise ValueError(f"{path} is empty: run the suite with STACKRL_TEST_CPU_LOG set")
    return rows


def summary(rows, top: int = 25) -> str:
    out = []
    total = sum(r[0] for r in rows)
    span = max(r[2] for r in rows) - min(r[1] for r in rows)
    out.append(
        f"{len(rows)} tests, {total:.0f} CPU seconds, {span:.0f} s from first start to last end"
    )
    for title, key in [
        ("per file", lambda nodeid: nodeid.split("::")[0]),
        ("per test function", lambda nodeid: nodeid.split("[")[0]),
    ]:
        cpu, count = collections.Counter(), collections.Counter()
        for c, _, _, _, nodeid in rows:
            cpu[key(nodeid)] += c
            count[key(nodeid)] += 1
        out.append(f"\nCPU seconds {title} (top {top}):")
        for name, c in cpu.most_common(top):
            out.append(f"{c:8.1f} {100 * c / total:5.1f}% {count[name]:4d}  {name}")
    out.append("\nper worker: busy wall seconds, CPU seconds, tests")
    workers = collections.defaultdict(list)
    for row in rows:
        workers[row[3]].append(row)
    for worker, wrows in sorted(workers.items()):
        busy = sum(end - start for _, start, end, _, _ in wrows)
        out.append(f"  {worker}: {busy:8.0f} {sum(r[0] for r in wrows):8.0f} {len(wrows):5d}")
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("log", help="the file STACKRL_TEST_CPU_LOG named")
    parser.add_argument("--top", type=int, default=25, help="rows per table (default 25)")
    parser.add_argument(
        "--write-slow",
        default=None,
        help="also write the tests that took at least --threshold CPU seconds, one node id a "
        "line, to this file (tests/slow_tests.txt: what `make test-fast` leaves out)",
    )
    parser.add_argument("--threshold", type=float, default=1.5, help="seconds (default 1.5)")
    ns = parser.parse_args(argv)
    if ns.top < 1:
        parser.error(f"--top={ns.top!r}: must be at least 1")
    try:
        rows = read(ns.log)
    except FileNotFoundError:
        print(f"error: {ns.log} does not exist", file=sys.stderr)
        return 2
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(summary(rows, ns.top))
    if ns.write_slow:
        slow = sorted({nodeid for cpu, _, _, _, nodeid in rows if cpu >= ns.threshold})
        header = (
            f"# Tests that took >= {ns.threshold:g} CPU s in a full run; `make test-fast` leaves\n"
            "# them out (tests/conftest.py marks them slow). Regenerate:\n"
            "#   rm -f /tmp/cpu.log && STACKRL_TEST_CPU_LOG=/tmp/cpu.log make test\n"
            "#   .venv/bin/python benchmarks/suite_cpu.py /tmp/cpu.log"
            f" --write-slow {ns.write_slow} --threshold {ns.threshold:g}\n"
        )
        with open(ns.write_slow, "w") as f:
            f.write(header + "".join(f"{nodeid}\n" for nodeid in slow))
        print(f"wrote {len(slow)} of {len(rows)} tests to {ns.write_slow}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
