"""A MAVProxy-style client: pymavlink connects over TCP to the vehicle's
tcpin endpoint (MAVProxy's habit with ArduPilot SITL on 5760; here a free
port, so tests never collide)."""

import time

import pytest

from gcs import Gcs, Sitl, free_tcp_port, mavutil

mav = mavutil.mavlink


@pytest.fixture
def tcp_gcs():
    port = free_tcp_port()
    sitl = Sitl([f"tcpin:127.0.0.1:{port}"], speedup=20.0)
    master = None
    try:
        deadline = time.monotonic() + 30.0
        while master is None:
            try:
                master = mavutil.mavlink_connection(
                    f"tcp:127.0.0.1:{port}", source_system=255, source_component=190, retries=0
                )
            except OSError:
                if time.monotonic() > deadline or not sitl.alive():
                    raise AssertionError(f"no TCP listener on {port}:\n{sitl.stderr_tail()}")
                time.sleep(0.1)
        gcs = Gcs(master, sitl)
        gcs.wait_type("HEARTBEAT", 30.0, lambda m: m.get_srcSystem() == 1 and m.get_srcComponent() == 1)
        master.target_system, master.target_component = 1, 1
        yield gcs
    finally:
        if master is not None:
            master.close()
        sitl.stop()


def test_tcp_client_names_modes_reads_parameters_and_changes_mode(tcp_gcs):
    gcs = tcp_gcs
    assert gcs.m.flightmode in ("MANUAL", "HOLD", "LOITER", "AUTO", "RTL", "GUIDED"), (
        f"MAVProxy would name the mode: {gcs.m.flightmode!r}"
    )
    v = gcs.get_param("WP_RADIUS")
    assert v > 0.0, "WP_RADIUS read over TCP is positive"
    gcs.m.set_mode("HOLD")
    ack = gcs.command_ack(mav.MAV_CMD_DO_SET_MODE)
    assert ack.result == mav.MAV_RESULT_ACCEPTED, f"HOLD accepted over TCP: {ack.result}"
    gcs.wait_mode("HOLD")
    assert gcs.m.flightmode == "HOLD", f"pymavlink names HOLD: {gcs.m.flightmode}"
