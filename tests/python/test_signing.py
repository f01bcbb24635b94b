"""MAVLink 2 signing end to end: `usv sitl --signing-key FILE` against
pymavlink's own signing (`setup_signing`, the code MAVProxy's `signing`
module uses), with the key derived as MAVProxy's `signing setup PASSPHRASE`
derives it (SHA-256 of the passphrase).

With a key every link is signed, so the udpout link here stands for a
non-loopback one. Floor: an unsigned ARM is refused, a signed ARM obeyed, a
replayed signed ARM refused. Every vehicle frame must pass pymavlink's
signature check (pymavlink drops frames that fail it).
"""

import hashlib

from conftest import SPEEDUP
from gcs import Gcs, Sitl, mavutil

mav = mavutil.mavlink
ARM = mav.MAV_CMD_COMPONENT_ARM_DISARM
REQUEST_MESSAGE = mav.MAV_CMD_REQUEST_MESSAGE


def ack_of_ping(gcs):
    """Sends a signed REQUEST_MESSAGE (AUTOPILOT_VERSION) and waits for its
    ACK: the vehicle handles a link's frames in order, so every frame sent
    before it has been handled. Returns the ARM ACKs seen meanwhile."""
    arm_acks = []

    def pred(m):
        if m.get_type() != "COMMAND_ACK":
            return None
        if m.command == ARM:
            arm_acks.append(m)
        return m if m.command == REQUEST_MESSAGE else None

    gcs.m.mav.command_long_send(1, 1, REQUEST_MESSAGE, 0, 148, 0, 0, 0, 0, 0, 0)
    ack = gcs.wait("COMMAND_ACK of the signed ping", 10.0, pred)
    assert ack.result == mav.MAV_RESULT_ACCEPTED
    return arm_acks


def next_heartbeat(gcs):
    return gcs.wait_type("HEARTBEAT", 5.0, lambda m: m.get_srcSystem() == 1 and m.get_srcComponent() == 1)


def test_signed_link_refuses_unsigned_and_replayed_arm(tmp_path):
    passphrase = "harbor-signing-test"
    keyfile = tmp_path / "mavlink-passphrase"
    keyfile.write_text(passphrase + "\n")
    keyfile.chmod(0o600)
    key = hashlib.sha256(passphrase.encode("ascii")).digest()  # MAVProxy's passphrase_to_key

    master = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=255, source_component=190)
    master.setup_signing(key, sign_outgoing=True)
    port = master.port.getsockname()[1]
    sitl = Sitl([f"udpout:127.0.0.1:{port}"], speedup=SPEEDUP, extra=["--signing-key", str(keyfile)])
    gcs = Gcs(master, sitl)
    ok = False
    try:
        hb = next_heartbeat(gcs)
        assert hb.get_signed(), "the vehicle signs its frames"
        master.target_system, master.target_component = 1, 1
        gcs.wait_prearm(120.0)

        # Unsigned ARM: refused (no ACK, still disarmed).
        master.mav.signing.sign_outgoing = False
        master.mav.command_long_send(1, 1, ARM, 0, 1, 0, 0, 0, 0, 0, 0)
        master.mav.signing.sign_outgoing = True
        assert ack_of_ping(gcs) == [], "an unsigned ARM was answered"
        assert not gcs.armed(next_heartbeat(gcs)), "an unsigned ARM armed the vehicle"

        # Signed ARM: obeyed. Its bytes are kept for the replay.
        signed_arm = master.mav.command_long_encode(1, 1, ARM, 0, 1, 0, 0, 0, 0, 0, 0).pack(master.mav)
        master.write(signed_arm)
        ack = gcs.command_ack(ARM)
        assert ack.result == mav.MAV_RESULT_ACCEPTED, f"signed ARM: {ack.result} {gcs.statustexts[-3:]}"
        gcs.wait_armed(True)

        ack = gcs.command_long(ARM, 0)
        assert ack.result == mav.MAV_RESULT_ACCEPTED, "signed disarm"
        gcs.wait_armed(False)

        # The signed ARM replayed byte for byte: refused.
        master.write(signed_arm)
        assert ack_of_ping(gcs) == [], "a replayed ARM was answered"
        assert not gcs.armed(next_heartbeat(gcs)), "a replayed ARM armed the vehicle"

        # Everything the vehicle sent passed pymavlink's check.
        s = master.mav.signing
        assert s.goodsig_count > 10 and s.badsig_count == 0, (s.goodsig_count, s.badsig_count)
        # The first drop is logged (later ones at most every 10 s, counted).
        log = (sitl.dir / "usv.stderr").read_text(errors="replace")
        assert "MAVLink 2 signing on every ground-station link" in log
        assert "dropped 1 frame(s)" in log and "unsigned" in log, sitl.stderr_tail()
        ok = True
    finally:
        master.close()
        sitl.stop(keep=not ok)
        if not ok:
            print(f"\nusv sitl logs kept in {sitl.dir}\n{sitl.stderr_tail()}")
