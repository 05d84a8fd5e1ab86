"""Benchmark of the pytest plugin's fixtures: what setting up and tearing down each one costs a test.

One in-process pytest session (``pytest.main``) over a generated test file whose tests do nothing but take a
fixture, ``--repeat`` times each; the session's own reports give each phase's duration. Baseline, measured in
the same session: a test taking only ``tmp_path`` (pytest's own per-test cost). Printed per fixture: median
setup and teardown in ms and their sum as a ratio to the baseline's.

- ``uwb_vehicle``: resolve and validate the scenario, build the SITL instance and the pymavlink clients;
  teardown: the thread check;
- ``uwb_companion``: resolve the scenario (the flight itself is the test's, so not counted);
- ``uwb_sitl``: start ``uwb-sitl serve`` (a Python process: imports, scenario, sockets) until its banner; stop
  it, wait for its ports to be free;
- ``kept logs``: saving the flight log, plot and timeline of a failed lockstep test (10 s flown), per test.

Run: ``.venv/bin/python bench/bench_plugin.py [--repeat 5]``.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import textwrap
import time
from pathlib import Path

import pytest

TESTS = """
import pytest

N = {repeat}

@pytest.mark.parametrize("i", range(N))
def test_baseline(i, tmp_path):
    pass

@pytest.mark.parametrize("i", range(N))
def test_uwb_vehicle(i, uwb_vehicle):
    pass

@pytest.mark.parametrize("i", range(N))
def test_uwb_companion(i, uwb_companion):
    pass

@pytest.mark.parametrize("i", range(N))
def test_uwb_sitl(i, uwb_sitl):
    pass
"""


class Durations:
    def __init__(self) -> None:
        self.by: dict[tuple[str, str], list[float]] = {}

    def pytest_runtest_logreport(self, report: pytest.TestReport) -> None:
        name = report.nodeid.split("::")[-1].split("[")[0].removeprefix("test_")
        self.by.setdefault((name, report.when), []).append(report.duration)


def _kept_logs_s(out: Path, repeat: int) -> float:
    from sitl.pytest_plugin import _save_track
    from sitl.testing import LockstepGcs

    gcs = LockstepGcs.for_scenario("sitl_default")
    gcs.record()
    gcs.fly_to_hold()
    gcs.run(max(0.0, 10.0 - gcs.now_us * 1e-6))
    times = []
    for i in range(repeat):
        t0 = time.perf_counter()
        _save_track(gcs.track(), out / f"keep{i}", "vehicle", lambda p: gcs.flight_log().save(p))
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeat", type=int, default=5, help="tests per fixture (default 5)")
    args = ap.parse_args(argv)
    if args.repeat < 1:
        ap.error("--repeat must be >= 1")
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        (d / "test_bench_fixtures.py").write_text(textwrap.dedent(TESTS.format(repeat=args.repeat)))
        (d / "pytest.ini").write_text("[pytest]\n")
        rec = Durations()
        code = pytest.main([str(d), "-q", "-p", "no:cacheprovider", "-p", "no:randomly", f"--basetemp={d / 'bt'}",
                            "--rootdir", str(d)], plugins=[rec])
        if code != 0:
            print(f"the benchmark session failed (exit {code})", file=sys.stderr)
            return 1
        keep_s = _kept_logs_s(d, args.repeat)

    def med(name: str, when: str) -> float:
        return statistics.median(rec.by[(name, when)]) * 1e3

    base = med("baseline", "setup") + med("baseline", "teardown")
    print(f"\nfixture setup/teardown, median of {args.repeat} tests (ms); ratio = (setup + teardown) / baseline")
    print(f"{'fixture':<16}{'setup':>10}{'teardown':>10}{'ratio':>10}")
    for name in ("baseline", "uwb_vehicle", "uwb_companion", "uwb_sitl"):
        s, t = med(name, "setup"), med(name, "teardown")
        print(f"{name:<16}{s:>10.1f}{t:>10.1f}{(s + t) / base:>10.1f}")
    print(f"{'kept logs':<16}{keep_s * 1e3:>10.1f}{'':>10}{keep_s * 1e3 / base:>10.1f}   (a failed 10 s lockstep test)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
