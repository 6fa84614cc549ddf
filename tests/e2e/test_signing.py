"""MAVLink 2 signing end to end: the daemon and the sitl both with a key, the test as a signing
ground station. Forged, unsigned and replayed frames are each rejected and counted; an unsigned
failure injection is refused by the sitl; a signed one is obeyed and flown."""
import hashlib
import math
import random

import birotor_mav as bm
from conftest import HOVER

LOCKSTEP = ["--lockstep"]
ACCEPTED = bm.mavlink.MAV_RESULT_ACCEPTED
KEY = hashlib.sha256(b"birotor e2e signing passphrase").digest()  # as MAVProxy derives it


def counter(gcs, comp, name):
    return gcs.ints.get((comp, name), 0)


def wait_counter(gcs, comp, name, at_least, timeout=10.0):
    gcs.wait_for(lambda: counter(gcs, comp, name) >= at_least, timeout,
                 f"{name} >= {at_least} from {bm.component_name(comp)}")


def unsigned_encoder():
    """The ground station's identity, but no key."""
    return bm.mavlink.MAVLink(None, srcSystem=bm.GCS_SYSTEM, srcComponent=bm.GCS_COMPONENT)


def target_msg(mav, n, e, d):
    return mav.set_position_target_local_ned_encode(
        0, bm.VEHICLE_SYSTEM, bm.DAEMON, bm.mavlink.MAV_FRAME_LOCAL_NED, bm.POSITION_ONLY,
        n, e, d, 0, 0, 0, 0, 0, 0, 0, 0)


def hover_at(gcs, target, timeout=60.0):
    gcs.wait_for(lambda: gcs.position() and math.dist(gcs.position(), target) < 0.3, timeout,
                 f"the vehicle at {target}")


def stays_away_from(gcs, target, vehicle_s, min_distance=2.0):
    """For `vehicle_s` of vehicle time, the vehicle never comes within `min_distance` of
    `target` (a refused set-point is several metres from where it holds)."""
    track0 = len(gcs.track)
    gcs.wait_vehicle_time(gcs.t + vehicle_s, 30)
    closest = min(math.dist(row[1:4], target) for row in gcs.track[track0:])
    assert closest > min_distance, f"moved towards the refused target {target}: {closest:.2f} m"


def test_signed_links_reject_forged_unsigned_and_replayed_frames(rig):
    key_file = rig.use_signing_key(KEY)
    rig.start(sitl=["--scenario", HOVER, "--signing-key", key_file, *LOCKSTEP],
              daemon=["--signing-key", key_file, *LOCKSTEP])
    gcs = rig.gcs
    # Everything below is heard only because it is correctly signed: pymavlink drops the rest.
    gcs.wait_heartbeats()
    gcs.wait_mode(bm.NOMINAL, 30)
    gcs.wait_for(lambda: gcs.t is not None, 30, "LOCAL_POSITION_NED")
    start = gcs.position()
    gcs.wait_for(lambda: (bm.DAEMON, "sig_bad") in gcs.ints, 10, "the daemon's sig_* counters")
    gcs.wait_for(lambda: (bm.SITL, "sig_bad") in gcs.ints, 10, "the sitl's sig_* counters")
    assert all(counter(gcs, c, n) == 0 for c in (bm.DAEMON, bm.SITL)
               for n in ("sig_bad", "sig_unsig", "sig_replay")), gcs.ints

    # A signed set-point is obeyed; its bytes are kept for the replay.
    a = (start[0] + 3.0, start[1], start[2])
    replay = gcs.send(bm.DAEMON, target_msg(gcs.mav, *a))
    assert replay[2] & 0x01, "the ground station signs"
    hover_at(gcs, a)
    b = (start[0], start[1] + 3.0, start[2])
    gcs.send(bm.DAEMON, target_msg(gcs.mav, *b))
    hover_at(gcs, b)

    # Forged: a fresh signed frame with its 6 signature bytes replaced by random ones.
    far = (start[0] - 8.0, start[1] - 8.0, start[2])
    forged = bytearray(target_msg(gcs.mav, *far).pack(gcs.mav))
    gcs.mav.seq = (gcs.mav.seq + 1) % 256
    rng = random.Random(20261215)
    forged[-6:] = bytes(rng.randrange(256) for _ in range(6))
    gcs.send_bytes(bm.DAEMON, bytes(forged))
    wait_counter(gcs, bm.DAEMON, "sig_bad", 1)

    # Unsigned: the same identity without a key.
    gcs.send_bytes(bm.DAEMON, target_msg(unsigned_encoder(), *far).pack(unsigned_encoder()))
    wait_counter(gcs, bm.DAEMON, "sig_unsig", 1)

    # Replayed: the signed frame that moved it to `a`, again.
    gcs.send_bytes(bm.DAEMON, replay)
    wait_counter(gcs, bm.DAEMON, "sig_replay", 1)

    stays_away_from(gcs, far, 3.0)
    assert math.dist(gcs.position(), b) < 0.3, ("left b after the refused frames", gcs.position())
    assert counter(gcs, bm.DAEMON, "sig_bad") == 1
    assert counter(gcs, bm.DAEMON, "sig_unsig") == 1
    assert counter(gcs, bm.DAEMON, "sig_replay") == 1
    assert gcs.daemon_mode() == bm.NOMINAL


def test_unsigned_injection_refused_signed_obeyed(rig):
    key_file = rig.use_signing_key(KEY)
    rig.start(sitl=["--scenario", HOVER, "--signing-key", key_file, *LOCKSTEP],
              daemon=["--signing-key", key_file, *LOCKSTEP])
    gcs = rig.gcs
    gcs.wait_heartbeats()
    gcs.wait_mode(bm.NOMINAL, 30)
    gcs.wait_for(lambda: gcs.t is not None, 30, "LOCAL_POSITION_NED")

    # Unsigned MAV_CMD_INJECT_FAILURE (motor 2 off): refused, counted, no ACK, no failure.
    enc = unsigned_encoder()
    acks0, texts0 = len(gcs.acks), len(gcs.texts)
    cmd = enc.command_long_encode(bm.VEHICLE_SYSTEM, bm.SITL, bm.mavlink.MAV_CMD_INJECT_FAILURE,
                                  0, bm.UNIT_MOTOR, bm.FAILURE_TYPES["off"], 2, 0, 0, 0, 0)
    gcs.send_bytes(bm.SITL, cmd.pack(enc))
    wait_counter(gcs, bm.SITL, "sig_unsig", 1)
    gcs.wait_vehicle_time(gcs.t + 2.0, 30)
    assert not [a for c, a in gcs.acks[acks0:] if c == bm.SITL], "the sitl answered"
    assert not [t for _, c, _, t in gcs.texts[texts0:] if "motor 2" in t], gcs.texts[texts0:]
    assert gcs.daemon_mode() == bm.NOMINAL

    # The same injection, signed: accepted, detected, flown to the ground.
    assert gcs.inject_motor(2, "off") == ACCEPTED
    # (Lockstep: the whole descent can fit between two 1 Hz HEARTBEATs.)
    gcs.wait_mode(bm.LANDED, 120)
    assert gcs.wait_text("motor 2 failed", 5, comp=bm.DAEMON, since=texts0)
    assert (bm.DAEMON, "detect_s") in gcs.floats
    assert abs(gcs.wait_float(bm.SITL, "td_vz", 10)) < 1.0
    assert counter(gcs, bm.SITL, "sig_unsig") == 1
    assert counter(gcs, bm.SITL, "sig_bad") == 0
