"""pymavlink over a serial ground-station link (`--gcs serial:PATH:57600`).

Two pty pairs stand for a pair of telemetry radios: `usv sitl` opens one
slave through a symlink (as a radio behind /dev/serial/by-id/...), pymavlink
opens the other as a 57600-baud serial port, and a thread copies bytes
between the two masters (the air between the radios). Closing the vehicle's
pty and removing its symlink is unplugging its radio. A pty needs no signing
key: only programs on this machine can reach it.
"""

import os
import select
import threading
import time
import tty

from gcs import Gcs, Sitl, mavutil

mav = mavutil.mavlink


def _raw_pty():
    master, slave = os.openpty()
    tty.setraw(slave)
    os.set_blocking(master, False)
    return master, slave


class Radios:
    """The vehicle's radio (a pty behind the symlink `link`) and the ground
    station's (a pty at `gcs_path`), and the air between them."""

    def __init__(self, link):
        self.link = str(link)
        self.gcs_master, self.gcs_slave = _raw_pty()
        self.gcs_path = os.ttyname(self.gcs_slave)
        self.lock = threading.Lock()
        self.vehicle = None
        self.stopped = False
        self.plug()
        self.thread = threading.Thread(target=self._air, daemon=True)
        self.thread.start()

    def plug(self):
        master, slave = _raw_pty()
        tmp = self.link + ".tmp"
        if os.path.lexists(tmp):
            os.unlink(tmp)
        os.symlink(os.ttyname(slave), tmp)
        os.replace(tmp, self.link)
        with self.lock:
            self.vehicle = (master, slave)

    def unplug(self):
        with self.lock:
            master, slave = self.vehicle
            self.vehicle = None
            os.unlink(self.link)
            os.close(master)
            os.close(slave)

    def close(self):
        self.stopped = True
        self.thread.join(timeout=5)
        if self.vehicle is not None:
            self.unplug()
        os.close(self.gcs_master)
        os.close(self.gcs_slave)

    def _air(self):
        while not self.stopped:
            # Under the lock: unplug never closes a descriptor in use here.
            with self.lock:
                fds = [self.gcs_master] + ([self.vehicle[0]] if self.vehicle else [])
                ready, _, _ = select.select(fds, [], [], 0.02)
                for fd in ready:
                    try:
                        data = os.read(fd, 4096)
                    except (BlockingIOError, OSError):
                        continue
                    if fd == self.gcs_master:
                        dst = self.vehicle[0] if self.vehicle else None  # no vehicle radio: lost
                    else:
                        dst = self.gcs_master
                    if dst is not None and data:
                        try:
                            os.write(dst, data)
                        except (BlockingIOError, OSError):
                            pass  # a full radio buffer drops bytes, as a radio would
            time.sleep(0.001)


def _log_has(sitl, needle, wall_s=30.0):
    deadline = time.monotonic() + wall_s
    while time.monotonic() < deadline:
        text = (sitl.dir / "usv.stderr").read_text(errors="replace")
        if needle(text):
            return True
        time.sleep(0.1)
    return False


def test_pymavlink_over_a_radio_link_params_arm_and_an_unplugged_radio(tmp_path):
    radios = Radios(tmp_path / "radio.tty")
    ep = f"serial:{radios.link}:57600"
    sitl = Sitl([ep], speedup=20.0)
    master = None
    failed = True
    try:
        master = mavutil.mavlink_connection(radios.gcs_path, baud=57600, source_system=255, source_component=190)
        gcs = Gcs(master, sitl)
        hb = gcs.wait_type("HEARTBEAT", 30.0, lambda m: m.get_srcSystem() == 1 and m.get_srcComponent() == 1)
        assert hb.type == mav.MAV_TYPE_SURFACE_BOAT, f"the vehicle's HEARTBEAT over the radio: {hb}"
        master.target_system, master.target_component = 1, 1

        params, count, missing = gcs.param_list()
        assert count == len(params) and "FS_GCS_ENABLE" in params and "WP_RADIUS" in params, (
            f"{len(params)} of {count} parameters over the radio, {len(missing)} re-read"
        )

        gcs.wait_prearm()
        ack = gcs.command_long(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        assert ack.result == mav.MAV_RESULT_ACCEPTED, f"arm over the radio: {ack.result}"
        gcs.wait_armed(True)
        ack = gcs.command_long(mav.MAV_CMD_COMPONENT_ARM_DISARM, 0)
        assert ack.result == mav.MAV_RESULT_ACCEPTED, f"disarm over the radio: {ack.result}"
        gcs.wait_armed(False)

        # Unplug the vehicle's radio: a log line, the vehicle runs on.
        before_ms = gcs.vehicle_ms
        radios.unplug()
        assert _log_has(sitl, lambda t: f"ground-station link {ep} lost" in t and "reopening" in t), (
            f"no log line about the lost radio:\n{sitl.stderr_tail()}"
        )
        time.sleep(1.0)
        assert sitl.alive(), f"usv sitl survived the unplugged radio:\n{sitl.stderr_tail()}"

        # Plug it back in at the same path: the link reopens by itself.
        radios.plug()
        gcs.drain()
        # The first timestamped message after the gap (tens of vehicle
        # seconds at --speedup 20) shows the vehicle's clock went on.
        gcs.wait("a timestamped message over the reopened link", 120.0, lambda m: gcs.vehicle_ms > before_ms + 1000)
        assert _log_has(sitl, lambda t: t.count(f"ground-station link {ep}: port open") >= 2), (
            f"the port was reopened:\n{sitl.stderr_tail()}"
        )
        assert gcs.get_param("WP_RADIUS") == params["WP_RADIUS"][0], "parameters read over the reopened link"
        failed = False
    finally:
        if master is not None:
            master.close()
        sitl.stop(keep=failed)
        radios.close()
        if failed:
            print(f"\nusv sitl logs kept in {sitl.dir}\n{sitl.stderr_tail()}")
