"""End to end, issue 13: the daemon in the monitor role beside `birotor sitl --autopilot`, a
vehicle that flies itself (its own quadrotor controller, set-points from the scenario or the
ground station) and streams its motor outputs (SERVO_OUTPUT_RAW, PWM µs). The daemon watches
those outputs, sends nothing until a failure, then claims the motors (COMMAND_LONG
MAV_CMD_USER_1, param1 = 1, acknowledged) and flies the emergency (README, "Beside an
autopilot"). The landings run with `--lockstep` on both: real time until the claim, then
lockstep on the daemon's answers, so that a daemon starved of the CPU on a loaded machine does
not let the autopilot's mixer (with a dead motor) fly stale periods; the stale override, its
lapse and the daemon's re-claim are tested on purpose, in real time, below."""
import math
import os
import signal
import time

import birotor_mav as bm
import fly_scenario
from conftest import HOVER
from test_flight import assert_landed, assert_stayed_nominal, daemon_texts, detection_text

CLAIM = bm.mavlink.MAV_CMD_USER_1  # 31010
MONITOR = ["--set", 'supervisor.nominal="monitor"']
# A 30 m leg north at the autopilot's 3 m/s, starting 1 s in: still cruising when the failure
# comes at 2 m/s.
LEG = ["--set", "autopilot.setpoints=[{ t_s = 1.0, position_m = [30.0, 0.0, -4.0] }]"]
LOCKSTEP = ["--lockstep"]


def start(rig, tmp_path, sitl=(), daemon=()):
    tlog = tmp_path / "daemon.tlog"
    rig.start(sitl=["--scenario", HOVER, "--autopilot", *sitl],
              daemon=[*MONITOR, "--tlog", tlog, *daemon])
    return tlog


def daemon_frames(tlog, kind):
    """The frames of type `kind` the daemon sent (its tlog holds what it sent and received)."""
    log = bm.mavutil.mavlink_connection(str(tlog), dialect="common")
    out = []
    while True:
        m = log.recv_match(type=kind)
        if m is None:
            return out
        if m.get_srcComponent() == bm.DAEMON:
            out.append(m)


def texts_of(r, comp, what):
    return [s["text"] for s in r["status_texts"] if s["component"] == comp and what in s["text"]]


def assert_silent_until_the_failure_then_claimed(r, tlog):
    """No actuator frame nor claim from the daemon before the failure; after it, one claim at
    least, acknowledged (the daemon's "motors claimed", the SITL's "motors claimed by 1/191"),
    and HIL_ACTUATOR_CONTROLS answering the states from the detection on."""
    fail_us = r["fail_s"] * 1e6
    actuators = daemon_frames(tlog, "HIL_ACTUATOR_CONTROLS")
    assert actuators, "the daemon never commanded the motors"
    # time_usec echoes the state answered: the first is the state of the detection.
    first = min(m.time_usec for m in actuators)
    assert first >= fail_us, (first, fail_us)
    assert first <= r["detect_s"] * 1e6 + 1, (first, r["detect_s"])
    claims = [m for m in daemon_frames(tlog, "COMMAND_LONG") if m.command == CLAIM]
    assert claims and all(m.param1 == 1.0 and m.target_component == bm.SITL for m in claims)
    assert texts_of(r, "daemon", "motors claimed"), r["status_texts"]
    assert texts_of(r, "sitl", "motors claimed by 1/191"), r["status_texts"]


def first_touchdown_speed(r):
    """The SITL's first "touchdown V m/s" (fly_scenario's td_vz is the last contact's)."""
    texts = texts_of(r, "sitl", "touchdown ")
    assert texts, r["status_texts"]
    return float(texts[0].split()[1])


def test_motor2_off_while_moving_is_detected_from_the_autopilots_outputs_claimed_and_landed(
        rig, tmp_path):
    tlog = start(rig, tmp_path, sitl=[*LEG, *LOCKSTEP], daemon=LOCKSTEP)
    r = fly_scenario.run(rig.gcs, motor=2, kind="off", after=1.0, at_speed=2.0, timeout=90)
    assert r["speed_at_failure_m_s"] >= 2.0, r
    # The fly role's bars (test_flight.py): within 0.2 m of the plan, under 0.5 m/s, ≤ 50 ms.
    assert_landed(r)
    assert first_touchdown_speed(r) < 0.5, r
    assert 0.0 <= r["detection_latency_s"] <= 0.050, r
    text = detection_text(r)
    assert "motor 2" in text and "1+3" in text, text
    # The daemon judged the autopilot's outputs: it used SERVO_OUTPUT_RAW, none was bad.
    rig.gcs.wait_for(lambda: rig.gcs.ints.get((bm.DAEMON, "out_ok"), 0) > 100, 5, "out_ok")
    assert rig.gcs.ints.get((bm.DAEMON, "out_bad"), 0) == 0
    # Its first command went out just before its claim: the SITL ignored that one alone.
    # The counter rides on the SITL's heartbeats (wall-clock 1 Hz) from the start, so a value
    # heard now may predate the failure: wait for the ignored command, then one more heartbeat.
    gcs = rig.gcs
    gcs.wait_for(lambda: gcs.ints.get((bm.SITL, "ovr_ignore"), 0) >= 1, 5, "ovr_ignore >= 1")
    n = len(gcs.modes)
    gcs.wait_for(lambda: [m for m in gcs.modes[n:] if m[1] == bm.SITL], 5, "a SITL HEARTBEAT")
    gcs.pump(0.1)  # its counters follow it
    assert gcs.ints[(bm.SITL, "ovr_ignore")] == 1
    rig.programs["daemon"].stop()  # its tlog complete (in lockstep it grows fast once landed)
    assert_silent_until_the_failure_then_claimed(r, tlog)


def test_propeller_lost_while_moving_is_detected_claimed_and_landed(rig, tmp_path):
    tlog = start(rig, tmp_path, sitl=[*LEG, *LOCKSTEP], daemon=LOCKSTEP)
    r = fly_scenario.run(rig.gcs, motor=3, kind="prop", after=1.0, at_speed=2.0, timeout=90)
    assert r["speed_at_failure_m_s"] >= 2.0, r
    assert_landed(r)
    assert first_touchdown_speed(r) < 0.5, r
    assert 0.0 <= r["detection_latency_s"] <= 0.150, r
    text = detection_text(r)
    assert "motor 3" in text and "2+4" in text, text
    # On the ground, the daemon gone: the SITL waits 0.5 s of wall time for its answer, then
    # runs on its own clock; the last command goes stale after 15 ms (the mixer's outputs
    # again), the claim lapses after 0.5 s, and the landed autopilot disarms.
    gcs = rig.gcs
    gcs.wait_for(lambda: (bm.SITL, "ovr_stale") in gcs.ints, 5, "the SITL's ovr_stale")
    spells = gcs.ints[(bm.SITL, "ovr_stale")]
    texts0 = len(gcs.texts)
    rig.programs["daemon"].stop()
    gcs.wait_text("override released: mixer flies", 5, comp=bm.SITL, since=texts0)
    # One more stale spell (its text is rate-limited with the others; the counter is not).
    gcs.wait_for(lambda: gcs.ints[(bm.SITL, "ovr_stale")] == spells + 1, 5, "ovr_stale + 1")
    n = len(gcs.modes)
    gcs.wait_for(lambda: [m for m in gcs.modes[n:] if m[1] == bm.SITL], 5, "a SITL HEARTBEAT")
    hb = gcs.heartbeats[bm.SITL]
    assert hb.autopilot == bm.mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
    assert not hb.base_mode & bm.mavlink.MAV_MODE_FLAG_SAFETY_ARMED, "disarmed once released"
    assert_silent_until_the_failure_then_claimed(r, tlog)


def test_a_lapsed_override_is_noticed_from_the_outputs_and_claimed_again(rig, tmp_path):
    # The daemon frozen (SIGSTOP) for 0.7 s in the emergency: the override goes stale, then the
    # claim lapses (0.5 s) and the autopilot's mixer flies. Resumed, the daemon sees outputs
    # unlike its commands (5 reports in a row), says so, counts it and claims again. 0.7 s of a
    # quadrotor mixer with a dead motor may well end the flight: the re-claim is the point.
    start(rig, tmp_path)
    gcs = rig.gcs
    gcs.wait_heartbeats()
    gcs.wait_mode(bm.NOMINAL, 30)
    gcs.wait_for(lambda: gcs.t is not None, 30, "the vehicle's LOCAL_POSITION_NED")
    gcs.wait_vehicle_time(gcs.t + 1.0, 30)
    texts0 = len(gcs.texts)
    assert gcs.inject_motor(2, "off") == bm.mavlink.MAV_RESULT_ACCEPTED
    gcs.wait_text("motors claimed", 5, comp=bm.DAEMON, since=texts0)
    gcs.run_for(0.2)
    pid = rig.programs["daemon"].proc.pid
    os.kill(pid, signal.SIGSTOP)
    try:
        time.sleep(0.7)
    finally:
        os.kill(pid, signal.SIGCONT)
    gcs.wait_text("override released: mixer flies", 5, comp=bm.SITL, since=texts0)
    gcs.wait_text("override not in effect: claiming again", 5, comp=bm.DAEMON, since=texts0)
    gcs.wait_for(lambda: len([t for _, c, _, t in gcs.texts[texts0:]
                              if c == bm.DAEMON and t == "motors claimed"]) >= 2, 5,
                 "the second \"motors claimed\"")
    gcs.wait_for(lambda: gcs.ints.get((bm.DAEMON, "ovr_stale"), 0) >= 1, 5, "ovr_stale >= 1")


def test_a_refused_claim_is_said_counted_and_retried_until_the_motors_are_free(rig, tmp_path):
    # The ground station holds the motors first (system 255): the daemon's claim is DENIED
    # ("motors held"); it says so, counts it and retries every retry_s (0.1 s) until the ground
    # station releases them, then flies the emergency.
    start(rig, tmp_path)
    gcs = rig.gcs
    gcs.wait_heartbeats()
    gcs.wait_mode(bm.NOMINAL, 30)
    gcs.wait_for(lambda: gcs.t is not None, 30, "the vehicle's LOCAL_POSITION_NED")
    ack = gcs.command_long(bm.SITL, CLAIM, [1.0])
    assert ack.result == bm.mavlink.MAV_RESULT_ACCEPTED
    # Held but never commanded by the ground station: the claim would lapse after 0.5 s, so it
    # is renewed (accepted again for the same claimant) while the daemon is refused.
    texts0 = len(gcs.texts)
    assert gcs.inject_motor(2, "off") == bm.mavlink.MAV_RESULT_ACCEPTED
    gcs.wait_text("claim refused: retrying", 5, comp=bm.DAEMON, since=texts0)
    for _ in range(3):
        gcs.command_long(bm.SITL, CLAIM, [1.0])
        gcs.run_for(0.1)
    gcs.wait_for(lambda: gcs.ints.get((bm.DAEMON, "ovr_refuse"), 0) >= 2, 5, "ovr_refuse >= 2")
    assert gcs.command_long(bm.SITL, CLAIM, [0.0]).result == bm.mavlink.MAV_RESULT_ACCEPTED
    gcs.wait_text("motors claimed", 5, comp=bm.DAEMON, since=texts0)
    mode = gcs.wait_mode((bm.LANDED, bm.TERMINATED), 60)
    # Half a second or more of the autopilot's mixer flying with a dead motor first: landing is
    # not the point here (the vehicle may have tumbled past recovery); the retry is.
    assert mode in (bm.LANDED, bm.TERMINATED)


def set_autopilot_position(gcs, n, e, d):
    """SET_POSITION_TARGET_LOCAL_NED to the autopilot (component 1), not the daemon."""
    t_ms = int((gcs.t or 0.0) * 1000) & 0xFFFFFFFF
    gcs.send(bm.SITL, gcs.mav.set_position_target_local_ned_encode(
        t_ms, bm.VEHICLE_SYSTEM, bm.SITL, bm.mavlink.MAV_FRAME_LOCAL_NED, bm.POSITION_ONLY,
        n, e, d, 0, 0, 0, 0, 0, 0, 0, 0))


def test_no_false_alarm_in_aggressive_manoeuvres_flown_by_the_autopilot(rig, tmp_path):
    # test_flight.py's manoeuvres, flown by the autopilot while the daemon watches its outputs
    # (motion cue against SERVO_OUTPUT_RAW, ESC cues): 4x real time, no override involved.
    tlog = start(rig, tmp_path, sitl=["--speed", "4"])
    gcs = rig.gcs
    gcs.wait_heartbeats()
    gcs.wait_mode(bm.NOMINAL, 30)
    gcs.wait_for(lambda: gcs.t is not None, 30, "the vehicle's LOCAL_POSITION_NED")
    gcs.wait_vehicle_time(gcs.t + 0.5, 30)
    texts0, modes0 = len(gcs.texts), len(gcs.modes)
    for target in [(10, 0, -4), (10, 10, -10), (0, 10, -4), (0, 0, -9), (-10, 0, -3), (0, 0, -4)]:
        set_autopilot_position(gcs, *target)
        gcs.wait_for(lambda: math.dist(gcs.position(), target) < 0.3, 60,
                     f"the vehicle to reach {target}")
    texts = daemon_texts(gcs, texts0)
    assert not [t for t in texts if "fail" in t or "motor" in t or "EMERGENCY" in t], texts
    assert_stayed_nominal(gcs, texts0, modes0)
    assert (bm.DAEMON, "detect_s") not in gcs.floats
    gcs.wait_for(lambda: gcs.ints.get((bm.DAEMON, "out_ok"), 0) > 1000, 5, "out_ok")
    rig.close()  # flush the tlog
    assert not daemon_frames(tlog, "HIL_ACTUATOR_CONTROLS")
    assert not daemon_frames(tlog, "COMMAND_LONG")
