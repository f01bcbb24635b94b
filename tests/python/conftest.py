"""Fixtures: a `usv sitl` per test, connected as QGroundControl would."""

import os
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

from gcs import Gcs, Sitl, mavutil  # noqa: E402

SPEEDUP = float(os.environ.get("USV_SPEEDUP", "20"))


def _connect_udpin():
    """A pymavlink udpin socket bound to port 0 (the OS picks a free port)."""
    master = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=255, source_component=190)
    port = master.port.getsockname()[1]
    return master, port


@pytest.fixture
def qgc(request):
    """(Gcs, Sitl): the vehicle sends udpout to our udpin port, as to QGroundControl."""
    master, port = _connect_udpin()
    sitl = Sitl([f"udpout:127.0.0.1:{port}"], speedup=SPEEDUP)
    gcs = Gcs(master, sitl)
    failed = True
    try:
        hb = gcs.wait_type("HEARTBEAT", 30.0, lambda m: m.get_srcSystem() == 1 and m.get_srcComponent() == 1)
        assert hb is not None
        master.target_system, master.target_component = 1, 1
        yield gcs, sitl
        failed = request.node.rep_call.failed if hasattr(request.node, "rep_call") else False
    finally:
        master.close()
        sitl.stop(keep=failed)
        if failed:
            print(f"\nusv sitl logs kept in {sitl.dir}\n{sitl.stderr_tail()}")


@pytest.hookimpl(tryfirst=True, hookwrapper=True)
def pytest_runtest_makereport(item, call):
    outcome = yield
    rep = outcome.get_result()
    setattr(item, "rep_" + rep.when, rep)
