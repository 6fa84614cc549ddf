"""End to end: the real `birotor sitl` and `birotor daemon` over MAVLink 2 on loopback UDP, driven
by the scripts in sitl/. Timing claims are in vehicle time, in lockstep wherever real time is not
the point."""
import csv
import math
import random
import socket
import subprocess

import pytest

import birotor_mav as bm
import fly_scenario
from conftest import BIROTOR, HOVER, ROOT

ACCEPTED = bm.mavlink.MAV_RESULT_ACCEPTED
DENIED = bm.mavlink.MAV_RESULT_DENIED
LOCKSTEP = ["--lockstep"]


def daemon_texts(gcs, since=0, max_severity=bm.mavlink.MAV_SEVERITY_DEBUG):
    return [text for _, comp, severity, text in gcs.texts[since:]
            if comp == bm.DAEMON and severity <= max_severity]


def daemon_modes(gcs, since=0):
    return [(mode, status) for _, comp, mode, status in gcs.modes[since:] if comp == bm.DAEMON]


def next_daemon_heartbeat(gcs, timeout=5.0):
    """Waits for a fresh daemon HEARTBEAT (they come at 1 Hz of wall time, and a lockstep
    manoeuvre can be over sooner) and returns its (custom_mode, system_status)."""
    n = len(gcs.modes)
    gcs.wait_for(lambda: daemon_modes(gcs, n), timeout, "a daemon HEARTBEAT")
    return daemon_modes(gcs, n)[0]


def assert_stayed_nominal(gcs, texts0, modes0):
    """No mode change since (texts0, modes0): no "mode ..." STATUSTEXT (the daemon sends one on
    each change), every HEARTBEAT since NOMINAL, including a fresh one."""
    changes = [t for t in daemon_texts(gcs, texts0) if t.startswith("mode ")]
    assert not changes, changes
    next_daemon_heartbeat(gcs)
    modes = daemon_modes(gcs, modes0)
    assert all(mode == bm.NOMINAL for mode, _ in modes), modes


def start_hovering(gcs, settle_s=1.0, timeout=30.0):
    """Waits for both programs, the daemon's NOMINAL mode and `settle_s` of vehicle time."""
    gcs.wait_heartbeats()
    gcs.wait_mode(bm.NOMINAL, timeout)
    gcs.wait_for(lambda: gcs.t is not None, timeout, "the vehicle's LOCAL_POSITION_NED")
    gcs.wait_vehicle_time(gcs.t + settle_s, timeout)


def assert_landed(r, max_error_m=0.2, max_vz=0.5):
    assert r["landed"], f"final mode {r['final_mode']}: {r}"
    assert r["landing_error_m"] < max_error_m, r
    assert abs(r["touchdown_vz_m_s"]) < max_vz, r


def detection_text(r):
    texts = [s["text"] for s in r["status_texts"]
             if s["component"] == "daemon" and s["severity"] <= bm.mavlink.MAV_SEVERITY_CRITICAL
             and "failed" in s["text"]]
    assert texts, f"no CRITICAL STATUSTEXT about the failure from the daemon: {r['status_texts']}"
    return texts[0]


@pytest.mark.parametrize("law", ["pid", "backstepping"])
def test_hover_motor2_off(rig, law):
    # The daemon is told the link's round trip (2 x 10 ms) and compensates it.
    rig.start(sitl=["--scenario", HOVER, "--delay-ms", "10", *LOCKSTEP],
              daemon=["--law", law, "--set", "supervisor.delay_compensation_ms=20", *LOCKSTEP])
    r = fly_scenario.run(rig.gcs, motor=2, kind="off", after=1.0, timeout=90)
    assert_landed(r)
    assert 0.0 <= r["detection_latency_s"] <= 0.050, r
    text = detection_text(r)
    assert "motor 2" in text and "1+3" in text and law in text, text
    # Configured for the PID, backstepping flies the spin-up (daemon.toml pid_engage_spin_rad_s).
    flies = "backstepping->pid" if law == "pid" else "backstepping"
    assert text.endswith(flies) and len(text.encode()) <= 50, text


def test_flying_2m_s_motor3_prop_backstepping(rig):
    rig.start(sitl=["--scenario", HOVER, *LOCKSTEP], daemon=["--law", "backstepping", *LOCKSTEP])
    # Far enough that the vehicle is still cruising (<= 3 m/s) when it reaches 2 m/s.
    r = fly_scenario.run(rig.gcs, move=(100.0, 0.0, -4.0), motor=3, kind="prop", after=0.0,
                         at_speed=2.0, timeout=90)
    assert r["speed_at_failure_m_s"] >= 2.0, r
    assert_landed(r)
    assert 0.0 <= r["detection_latency_s"] <= 0.150, r
    text = detection_text(r)
    assert "motor 3" in text and "2+4" in text and "backstepping" in text, text


def daemon_texts_of(r, what):
    return [s["text"] for s in r["status_texts"] if s["component"] == "daemon" and what in s["text"]]


def test_no_esc_telemetry_prop_lost_at_2m_s_is_detected_from_motion_and_landed(rig):
    # A vehicle without ESC telemetry (plain PWM): the SITL sends no ESC_STATUS nor ESC_INFO, so
    # only the motion cue can see the failure. A lost propeller at 2 m/s gives about 19 rad/s²
    # about y at once (SPEC §9): the first state after it shows it, one 10 ms period later.
    rig.start(sitl=["--scenario", HOVER, "--no-esc", *LOCKSTEP],
              daemon=["--law", "backstepping", *LOCKSTEP])
    r = fly_scenario.run(rig.gcs, move=(100.0, 0.0, -4.0), motor=3, kind="prop", after=0.0,
                         at_speed=2.0, timeout=90)
    assert r["speed_at_failure_m_s"] >= 2.0, r
    assert 0.0 <= r["detection_latency_s"] <= 0.020, r
    text = detection_text(r)
    assert "motor 3" in text and "2+4" in text, text
    assert daemon_texts_of(r, "motor 3 detected by motion"), r["status_texts"]
    # No ESC telemetry ever arrived, so none was lost either, and nothing was taken for it.
    assert not daemon_texts_of(r, "ESC telemetry lost"), r["status_texts"]
    assert_landed(r)


def test_no_esc_telemetry_on_the_realistic_plant_the_lost_prop_is_detected_from_motion(rig):
    # The same without ESC telemetry on the realistic plant (motor lag, estimate noise and 10 ms
    # latency, wind, mismatch), which also sends HIGHRES_IMU at 500 Hz (gyro noise 0.015 rad/s,
    # 2 ms late): the motion cue judges the gyro samples, not the 100 Hz state. A lost propeller
    # at 2 m/s leaves ≈ 19 rad/s² along its signature at once (SPEC §9), past the IMU cue's
    # 0.1 rad/s threshold in ≈ 6 ms; with the 4 ms block, the 2 ms latency and the next 10 ms
    # control step the detection comes within 30 ms (the 100 Hz cue: within 50 ms). The landing
    # is not asserted here (the campaign measures it).
    rig.start(sitl=["--scenario", HOVER, "--no-esc", "--plant", "config/realistic.toml",
                    *LOCKSTEP],
              daemon=["--law", "backstepping", "--set", "supervisor.delay_compensation_ms=10",
                      *LOCKSTEP])
    gcs = rig.gcs
    start_hovering(gcs)
    # The daemon takes the IMU stream (its counter reaches the ground station at 1 Hz).
    gcs.wait_for(lambda: gcs.ints.get((bm.DAEMON, "imu_ok"), 0) >= 250, 10, "imu_ok >= 250")
    assert gcs.ints.get((bm.DAEMON, "imu_bad"), 0) == 0
    gcs.set_position(100.0, 0.0, -4.0)
    gcs.wait_for(lambda: gcs.speed() >= 2.0, 30, "speed >= 2 m/s")
    assert gcs.inject_motor(3, "prop") == ACCEPTED
    fail_s = gcs.wait_float(bm.SITL, "fail_s", 10)
    detect_s = gcs.wait_float(bm.DAEMON, "detect_s", 10)
    assert 0.0 <= detect_s - fail_s <= 0.030, (fail_s, detect_s)
    gcs.wait_for(lambda: [t for t in daemon_texts(gcs) if "detected by" in t], 10,
                 "the daemon's detection text")
    assert "motor 3 detected by motion" in daemon_texts(gcs), daemon_texts(gcs)
    failed = [t for t in daemon_texts(gcs) if "failed" in t]
    assert failed and failed[0].startswith("motor 3 failed, 1 off: 2+4"), failed


def read_tlog_odometry(path):
    """{round(t / 10 ms): (x, y, z)} from the sitl's own ODOMETRY messages in a tlog."""
    log = bm.mavutil.mavlink_connection(str(path), dialect="common")
    states = {}
    try:
        while (m := log.recv_match(type="ODOMETRY")) is not None:
            if (m.get_srcSystem(), m.get_srcComponent()) != (bm.VEHICLE_SYSTEM, bm.SITL):
                continue
            k = round(m.time_usec / 10_000)
            assert abs(m.time_usec - k * 10_000) <= 100, f"ODOMETRY off the 10 ms grid: {m}"
            states[k] = (m.x, m.y, m.z)
    finally:
        log.close()
    return states


def read_sim_timeseries(path):
    """{round(t / 10 ms): (x, y, z)} from `birotor sim`'s timeseries.csv."""
    with open(path, newline="") as f:
        return {round(float(row["t"]) * 100): (float(row["x"]), float(row["y"]), float(row["z"]))
                for row in csv.DictReader(f)}


@pytest.mark.parametrize("law", ["pid", "backstepping"])
def test_case_study_over_the_wire_matches_offline_sim(rig, tmp_path, law):
    tlog = tmp_path / "sitl.tlog"
    rig.start(sitl=["--scenario", "config/sitl-case-study.toml", "--tlog", tlog,
                    "--duration-s", "30", *LOCKSTEP],
              daemon=["--config", "config/daemon-case-study.toml", "--law", law, *LOCKSTEP])
    sitl = rig.programs["sitl"]
    # Keep draining the ground-station socket while the sitl runs its 30 s of vehicle time.
    rig.gcs.wait_for(lambda: sitl.proc.poll() is not None, 120, "the sitl to finish 30 s")
    assert sitl.proc.returncode == 0, f"sitl exit code {sitl.proc.returncode}"
    out = tmp_path / "sim"
    subprocess.run([str(BIROTOR), "sim", "--scenario", "config/case-study.toml", "--controller", law,
                    "--out", str(out)], cwd=ROOT, check=True, capture_output=True, timeout=120)

    reference = read_sim_timeseries(out / law / "timeseries.csv")
    wire = read_tlog_odometry(tlog)
    # Every tick of the whole 30 s run (3001 rows) is compared: none may be missing.
    assert len(reference) == 3001, len(reference)
    missing = sorted(set(reference) - set(wire))
    assert not missing, f"{len(missing)} ticks missing from the tlog, first at t = {missing[0] / 100} s"
    worst_k = max(reference, key=lambda k: math.dist(reference[k], wire[k]))
    worst = math.dist(reference[worst_k], wire[worst_k])
    # ODOMETRY carries float32 positions: at up to 4 m from the origin half an ulp is 0.24 µm,
    # and the daemon's laws fly on those rounded states. 1 µm (a few ulp) bounds that rounding;
    # anything the wire did beyond it (a lost, doubled or reordered tick, a unit or frame error)
    # is millimetres or more. Measured: 0.14 µm.
    assert worst < 1e-6, (f"max position difference {worst * 1e6:.3f} µm at t = {worst_k / 100} s: "
                          f"wire {wire[worst_k]}, offline {reference[worst_k]}")


def random_garbage(rng, n):
    """`n` datagrams of random bytes; every other one without MAVLink start bytes (0xFD, 0xFE), so
    that some bytes are surely undecodable rather than bad frames."""
    out = []
    for i in range(n):
        data = bytes(rng.randrange(256) for _ in range(rng.randrange(8, 280)))
        if i % 2:
            data = data.replace(b"\xfd", b"\x00").replace(b"\xfe", b"\x00")
        out.append(data)
    return out


def nan_odometry(time_usec):
    """An ODOMETRY from system 1 component 1 (the vehicle's identity) with a NaN position."""
    encoder = bm.mavlink.MAVLink(None, srcSystem=bm.VEHICLE_SYSTEM, srcComponent=bm.SITL)
    nan = float("nan")
    frame = bm.mavlink.MAV_FRAME_LOCAL_NED
    msg = encoder.odometry_encode(time_usec, frame, frame, nan, nan, nan, [1.0, 0.0, 0.0, 0.0],
                                  0.0, 0.0, 0.0, 0.0, 0.0, 0.0, [nan] + [0.0] * 20,
                                  [nan] + [0.0] * 20, 0, 0, 0)
    return msg.pack(encoder)


def test_bad_input_is_counted_and_the_vehicle_keeps_flying(rig):
    # Bad input from the vehicle's own (locked) address goes through a proxy on the vehicle link;
    # the same from another socket is dropped before it is even decoded.
    rig.start(sitl=["--scenario", HOVER, *LOCKSTEP], daemon=LOCKSTEP, proxy={})
    gcs = rig.gcs
    start_hovering(gcs)
    z_ref = gcs.position()[2]
    track0, texts0, modes0 = len(gcs.track), len(gcs.texts), len(gcs.modes)

    garbage = random_garbage(random.Random(20261213), 20)
    for datagram in garbage:
        rig.proxy.inject(datagram)
    rig.proxy.inject(b"")
    rig.proxy.inject(nan_odometry(int(gcs.t * 1e6)))
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        for datagram in garbage:
            sock.sendto(datagram, ("127.0.0.1", rig.vehicle_port))
    assert gcs.inject_motor(7, "off") == DENIED

    def counted():
        ints = gcs.ints
        return (ints.get((bm.DAEMON, "rx_garbage"), 0) >= 10
                and ints.get((bm.DAEMON, "st_nonfin"), 0) == 1
                and ints.get((bm.DAEMON, "dg_empty"), 0) == 1
                and ints.get((bm.DAEMON, "dg_foreign"), 0) == len(garbage))
    gcs.wait_for(counted, 20, "rx_garbage >= 10, st_nonfin, dg_empty 1, dg_foreign 20")
    gcs.wait_vehicle_time(gcs.t + 1.0, 20)

    assert_stayed_nominal(gcs, texts0, modes0)
    assert (bm.DAEMON, "detect_s") not in gcs.floats
    heights = [row[3] for row in gcs.track[track0:]]
    assert max(abs(z - z_ref) for z in heights) < 0.2, (z_ref, min(heights), max(heights))


def test_state_cut_is_reported_and_recovered_real_time(rig):
    rig.start(sitl=["--scenario", HOVER], daemon=[])
    gcs = rig.gcs
    start_hovering(gcs)
    z_ref = gcs.position()[2]
    track0, texts0, modes0 = len(gcs.track), len(gcs.texts), len(gcs.modes)

    assert gcs.inject_signal("off") == ACCEPTED
    gcs.run_for(0.5)  # the cut itself: 0.5 s of wall time
    assert gcs.inject_signal("ok") == ACCEPTED

    gcs.wait_text("state back", 10, comp=bm.DAEMON, since=texts0)
    modes_at_back = len(gcs.modes)
    gcs.wait_for(lambda: any(status == bm.mavlink.MAV_STATE_ACTIVE
                             for _, status in daemon_modes(gcs, modes_at_back)),
                 5, "a daemon HEARTBEAT with system_status ACTIVE after the recovery")
    gcs.wait_for(lambda: gcs.ints.get((bm.DAEMON, "st_stale"), 0) >= 1, 5, "st_stale >= 1")

    # Reported once (the daemon sends a CRITICAL HEARTBEAT with the report, so one is seen even
    # within a 0.5 s cut), and back once.
    texts = daemon_texts(gcs, texts0)
    assert texts.count("state stale: hover thrust") == 1, texts
    assert texts.count("state back") == 1, texts
    assert "state stale: slow descent" not in texts, texts  # the cut was shorter than 2 s
    critical = [s for m, s in daemon_modes(gcs, modes0) if s == bm.mavlink.MAV_STATE_CRITICAL]
    assert critical, daemon_modes(gcs, modes0)
    assert_stayed_nominal(gcs, texts0, modes0)
    heights = [row[3] for row in gcs.track[track0:]]
    assert max(abs(z - z_ref) for z in heights) < 0.5, (z_ref, min(heights), max(heights))


def test_no_false_alarm_in_aggressive_manoeuvres(rig):
    rig.start(sitl=["--scenario", HOVER, *LOCKSTEP], daemon=LOCKSTEP)
    gcs = rig.gcs
    start_hovering(gcs, settle_s=0.5)
    texts0, modes0 = len(gcs.texts), len(gcs.modes)

    # 10 m steps, with climbs and descents of up to 6 m.
    for target in [(10, 0, -4), (10, 10, -10), (0, 10, -4), (0, 0, -9), (-10, 0, -3), (0, 0, -4)]:
        gcs.set_position(*target)
        gcs.wait_for(lambda: math.dist(gcs.position(), target) < 0.3, 60,
                     f"the vehicle to reach {target}")

    texts = daemon_texts(gcs, texts0)
    assert not [t for t in texts if "fail" in t or "motor" in t or "EMERGENCY" in t], texts
    assert_stayed_nominal(gcs, texts0, modes0)
    assert (bm.DAEMON, "detect_s") not in gcs.floats
