"""The plugin as a user meets it: pytest sessions on test files of their own (subprocesses, no conftest):
collection-time errors, kept logs of a failed test, the seed option, served SITLs under pytest-xdist."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

pytestmark = pytest.mark.timeout(240)


def _session(tmp_path: Path, files: dict[str, str], *args: str, timeout_s: float = 200.0) -> tuple[int, str]:
    for name, text in files.items():
        (tmp_path / name).write_text(textwrap.dedent(text), encoding="utf-8")
    (tmp_path / "pytest.ini").write_text("[pytest]\n", encoding="utf-8")  # not the project's configuration
    p = subprocess.run([sys.executable, "-m", "pytest", str(tmp_path), "-p", "no:cacheprovider",
                        f"--basetemp={tmp_path / 'tmp'}", *args],
                       capture_output=True, text=True, timeout=timeout_s, cwd=tmp_path)
    return p.returncode, p.stdout + p.stderr


BAD = {
    "test_bad_scenario.py": """
        import pytest

        @pytest.mark.uwb_scenario("hovr")
        def test_x(uwb_vehicle):
            pass
    """,
    "test_bad_fault.py": """
        import pytest

        @pytest.mark.uwb_scenario("hover", faults=[{"kind": "propeller_los", "t_s": 1.0}])
        def test_x(uwb_companion):
            pass
    """,
    "test_bad_param.py": """
        import pytest

        @pytest.mark.parametrize("uwb_vehicle", [{"sead": 3}], indirect=True)
        def test_x(uwb_vehicle):
            pass
    """,
    "test_bad_px4.py": """
        import pytest

        @pytest.mark.uwb_scenario("sitl_default", params={"MIS_TAKEOF_ALT": 3.0})
        def test_x(uwb_vehicle):
            pass
    """,
    "test_bad_rotor.py": """
        import pytest
        from sitl.testing import faults

        @pytest.mark.uwb_scenario("hover", faults=[faults.propeller_loss(rotor=5, when=lambda s: s.t_s > 3)])
        def test_x(uwb_companion):
            pass
    """,
    "test_served_condition.py": """
        import pytest
        from sitl.testing import faults

        @pytest.mark.uwb_scenario(faults=[faults.uwb_cut(when=lambda s: s.position_m[2] > 1)])
        def test_x(uwb_sitl):
            pass
    """,
    "test_bad_marker_key.py": """
        import pytest

        @pytest.mark.uwb_scenario("hover", seeds=3)
        def test_x(uwb_vehicle):
            pass
    """,
}


def test_bad_fixture_input_is_a_clear_error_at_collection_time(tmp_path: Path) -> None:
    code, out = _session(tmp_path, BAD, "--collect-only", "-q", timeout_s=120.0)
    assert code == 2, out  # interrupted: errors during collection, nothing run
    assert "7 errors" in out
    assert "test_bad_scenario.py::test_x: uwb_vehicle: unknown scenario 'hovr': expected one of" in out
    assert "test_bad_fault.py::test_x: uwb_companion: unknown fault kind 'propeller_los'" in out
    assert "test_bad_param.py::test_x: uwb_vehicle: uwb_vehicle parameter: unknown key(s) 'sead'" in out
    assert "MIS_TAKEOF_ALT" in out and "expected a PX4 v1.16 parameter name" in out
    assert "rotor = 5" in out
    assert "the served vehicle (its own process) takes time-triggered vehicle faults only" in out
    assert "uwb_scenario: unknown key(s) 'seeds'" in out
    assert "Traceback" not in out and "pytest_plugin.py" not in out
    code, out = _session(tmp_path, {}, "--uwb-speed", "0", "--collect-only", "-q", timeout_s=120.0)
    assert code == 4 and "--uwb-speed 0: expected a speed factor > 0" in out and "Traceback" not in out, out


GOOD = {
    "test_user.py": """
        import pytest
        from sitl.testing import assert_inside_box

        def test_seed_from_the_command_line(uwb_vehicle):
            assert uwb_vehicle.instance.scenario.seed == 11

        @pytest.mark.uwb_scenario("sitl_default", seed=3)
        def test_the_marker_seed_wins(uwb_vehicle):
            assert uwb_vehicle.instance.scenario.seed == 3

        def test_a_thread_left_running_is_an_error_at_teardown(uwb_vehicle):
            import threading, time
            threading.Thread(target=time.sleep, args=(4.0,), name="leaker", daemon=True).start()

        def test_a_red_test_keeps_its_log(uwb_vehicle):
            uwb_vehicle.fly_to_hold()
            assert_inside_box(uwb_vehicle, [-1, -1, 0], [1, 1, 1.0])   # it climbs to 2.5 m: fails
    """,
}


def test_a_failed_test_keeps_its_flight_log_plot_and_timeline_and_a_leak_is_an_error(tmp_path: Path) -> None:
    code, out = _session(tmp_path, GOOD, "--uwb-seed", "11", "-p", "no:randomly", "-n", "2")  # under xdist too
    assert code == 1 and "1 failed, 3 passed, 1 error" in out, out
    assert "uwb_vehicle left 1 thread(s) running: leaker" in out
    assert "left the box [-1.0, -1.0, 0.0] .. [1.0, 1.0, 1.0] m at" in out
    assert "uwb flight logs" in out and "uwb: kept flight logs" in out
    paths = sorted({Path(line.split(maxsplit=1)[1]) for line in out.splitlines()  # report and summary
                    if line.startswith(("  log ", "  plot ", "  timeline "))})
    assert all(p.is_file() for p in paths)
    # the red test's and the one that errored at teardown, each under its own tmp_path
    assert {p.parent.parent.name[:24] for p in paths} == {"test_a_red_test_keeps_it", "test_a_thread_left_runni"}
    paths = [p for p in paths if "test_a_red_test_keeps_its_log" in str(p)]
    assert sorted(p.suffix for p in paths) == [".npz", ".png", ".txt"]
    from uwbproto.flightlog import load_flightlog

    log = load_flightlog(next(p for p in paths if p.suffix == ".npz"))
    assert log.meta["seed"] == 11 and log.truth_pos_m[:, 2].max() > 2.0
    assert np.all(np.diff(log.truth_t_us) == 10_000)                      # the truth at 100 Hz
    assert "AUTO.TAKEOFF" in next(p for p in paths if p.suffix == ".txt").read_text()
    # only the failed test's logs are kept without --uwb-keep-logs
    assert not list((tmp_path / "tmp").glob("test_seed_from_the_command0/uwb"))


SERVED = {
    "test_served.py": """
        import pytest
        from pymavlink import mavutil

        @pytest.mark.parametrize("n", [0, 1])
        def test_a_served_vehicle_talks_mavlink(uwb_sitl, n, tmp_path_factory):
            link = mavutil.mavlink_connection(uwb_sitl.pymavlink_url, source_system=245)
            try:
                hb = link.wait_heartbeat(timeout=15)
            finally:
                link.close()
            assert hb is not None and hb.get_srcSystem() == uwb_sitl.system_id == 1 + uwb_sitl.instance
            out = tmp_path_factory.getbasetemp().parent / f"instance{n}.txt"
            out.write_text(str(uwb_sitl.instance))
    """,
}


@pytest.mark.integration
def test_two_served_vehicles_under_xdist_take_different_instances_and_leave_nothing(tmp_path: Path) -> None:
    code, out = _session(tmp_path, SERVED, "-n", "2", "-p", "no:randomly", "--uwb-speed", "2")
    assert code == 0 and "2 passed" in out, out
    instances = sorted(int(p.read_text()) for p in (tmp_path / "tmp").glob("instance*.txt"))
    assert len(instances) == 2 and instances[0] != instances[1], (instances, out)
    from sitl.testing import udp_port_free

    assert all(udp_port_free(14580 + i) and udp_port_free(18570 + i) for i in instances)
