"""End to end, the safety paths that need the real programs and the network: the lockstep re-send
when a datagram is lost (dropped on purpose by a proxy), the stale-state ladder past 2 s, the
UNSUPPORTED ACK and command target filtering, and the tlog flushed on SIGINT/SIGTERM and read
back."""
import math
import signal
import time
import tomllib

import pytest

import birotor_mav as bm
from conftest import HOVER, ROOT
from udp_proxy import HIL_ACTUATOR_CONTROLS, ODOMETRY, time_usec

ACCEPTED = bm.mavlink.MAV_RESULT_ACCEPTED
UNSUPPORTED = bm.mavlink.MAV_RESULT_UNSUPPORTED
LOCKSTEP = ["--lockstep"]


def pelican():
    with open(ROOT / "config" / "pelican.toml", "rb") as f:
        return tomllib.load(f)


def start_hovering(gcs, settle_s=1.0, timeout=30.0):
    gcs.wait_heartbeats()
    gcs.wait_mode(bm.NOMINAL, timeout)
    gcs.wait_for(lambda: gcs.t is not None, timeout, "the vehicle's LOCAL_POSITION_NED")
    gcs.wait_vehicle_time(gcs.t + settle_s, timeout)


@pytest.fixture
def proxy_rig(rig):
    """The rig with a proxy on the vehicle link that drops one datagram, in lockstep."""
    def start(drop):
        rig.start(sitl=["--scenario", HOVER, *LOCKSTEP], daemon=LOCKSTEP,
                  proxy={"drop_once": drop})
        return rig.proxy
    yield rig, start


@pytest.mark.parametrize("lost", ["state", "command"])
def test_lockstep_survives_a_lost_datagram(proxy_rig, lost):
    """Lockstep: the sitl re-sends the state every 50 ms of wall time while it waits, so a lost
    state (or a lost answer) cannot deadlock the loop; the daemon answers a re-sent state with
    the same command again."""
    rig, start = proxy_rig
    t_drop = 2_000_000  # vehicle time, µs

    if lost == "state":
        proxy = start(lambda msgid, p: msgid == ODOMETRY and time_usec(p) >= t_drop)
    else:
        proxy = start(lambda msgid, p: msgid == HIL_ACTUATOR_CONTROLS and time_usec(p) >= t_drop)
    gcs = rig.gcs
    start_hovering(gcs)
    gcs.wait_vehicle_time(t_drop / 1e6 + 2.0, 30)  # the loop went on past the loss
    assert proxy.dropped is not None, "nothing was dropped"
    msgid, t_us, wall = proxy.dropped

    states = [(w, p) for w, d, m, t, p in proxy.log if m == ODOMETRY and t == t_us]
    answers = [(w, p) for w, d, m, t, p in proxy.log if m == HIL_ACTUATOR_CONTROLS and t == t_us]
    # The state of t_us went out (at least) twice: once, then again after 50 ms of waiting.
    assert len(states) >= 2, states
    gap = states[1][0] - states[0][0]
    assert 0.045 <= gap <= 0.5, f"re-sent {gap * 1000:.0f} ms after the first (50 ms expected)"
    if lost == "state":
        # The first copy was the lost one; one answer, to the re-sent copy.
        assert len(answers) >= 1, answers
    else:
        # The lost answer, then the answer to the re-sent state: the same command again.
        assert len(answers) >= 2, answers
        payload = [f[10:10 + f[1]] for _, f in answers[:2]]  # the sequence numbers differ
        assert payload[0] == payload[1], "the re-sent state got a different answer"
    # Exactly one answer per accepted state elsewhere: no state after the loss went unanswered.
    log = list(proxy.log)  # one snapshot: the loop is still running
    answered = {t for _, d, m, t, _ in log if m == HIL_ACTUATOR_CONTROLS}
    sent = sorted({t for _, d, m, t, _ in log if m == ODOMETRY})
    missing = [t for t in sent[:-1] if t not in answered]
    assert not missing, f"states went unanswered: {missing[:5]} of {len(sent)}"


def actuator_outputs(gcs):
    """Records (wall time, rad/s of the 4 motors) of the daemon's ACTUATOR_OUTPUT_STATUS."""
    out = []

    def listen(msg, comp):
        if comp == bm.DAEMON and msg.get_type() == "ACTUATOR_OUTPUT_STATUS":
            out.append((time.monotonic(), list(msg.actuator[:4])))
    gcs.listeners.append(listen)
    return out


def test_stale_state_ladder_real_time(rig):
    """README: stale state (100 ms of wall time) is reported once, hover thrust with zero torque;
    after 2 s a slow open-loop descent at 90 % of the weight; "state back" when it returns."""
    v = pelican()
    weight = v["mass_kg"] * v["gravity_m_s2"]
    rho, arm = v["thrust_coefficient_n_s2"], v["arm_length_m"]
    rig.start(sitl=["--scenario", HOVER], daemon=[])
    gcs = rig.gcs
    outputs = actuator_outputs(gcs)
    start_hovering(gcs)
    texts0, modes0 = len(gcs.texts), len(gcs.modes)

    assert gcs.inject_signal("off") == ACCEPTED
    t_cut = time.monotonic()
    gcs.run_for(3.0)
    assert gcs.inject_signal("ok") == ACCEPTED
    gcs.wait_text("state back", 10, comp=bm.DAEMON, since=texts0)
    modes_at_back = len(gcs.modes)
    # HEARTBEATs come at 1 Hz: wait for the first one after the recovery.
    gcs.wait_for(lambda: any(s == bm.mavlink.MAV_STATE_ACTIVE
                             for _, c, _, s in gcs.modes[modes_at_back:] if c == bm.DAEMON),
                 5, "a daemon HEARTBEAT with system_status ACTIVE after the recovery")

    def thrust_and_torque(w):
        s = [x * x for x in w]
        u = rho * sum(s)
        return u / weight, arm * rho * math.hypot(s[1] - s[3], s[2] - s[0])

    # 0.5 s of margin before each rung's change: the cut starts before its ACK arrives here, and
    # three processes share a loaded machine.
    hover = [w for t, w in outputs if t_cut + 0.3 <= t <= t_cut + 1.5]
    descent = [w for t, w in outputs if t_cut + 2.5 <= t <= t_cut + 2.9]
    assert len(hover) >= 10 and len(descent) >= 5, (len(hover), len(descent))
    for w in hover:
        u, tau = thrust_and_torque(w)
        assert abs(u - 1.0) < 0.01 and tau < 1e-3, (u, tau, w)
    for w in descent:
        u, tau = thrust_and_torque(w)
        assert abs(u - 0.9) < 0.01 and tau < 1e-3, (u, tau, w)

    texts = [t for _, c, _, t in gcs.texts[texts0:] if c == bm.DAEMON]
    assert texts.count("state stale: hover thrust") == 1, texts
    assert texts.count("state stale: slow descent") == 1, texts
    assert texts.count("state back") == 1, texts
    statuses = [s for _, c, _, s in gcs.modes[modes0:modes_at_back] if c == bm.DAEMON]
    assert bm.mavlink.MAV_STATE_CRITICAL in statuses, statuses
    assert gcs.daemon_mode() == bm.NOMINAL


def test_stale_state_in_emergency_flies_the_pair_open_loop(rig):
    """Staleness during EMERGENCY: the surviving pair alone, at the weight with zero torque, then
    90 % after 2 s; the opposite pair stays off throughout."""
    v = pelican()
    weight = v["mass_kg"] * v["gravity_m_s2"]
    rho = v["thrust_coefficient_n_s2"]
    rig.start(sitl=["--scenario", HOVER], daemon=[])
    gcs = rig.gcs
    outputs = actuator_outputs(gcs)
    start_hovering(gcs)
    assert gcs.inject_motor(2, "off") == ACCEPTED
    gcs.wait_mode(bm.EMERGENCY, 5)
    gcs.run_for(1.0)
    texts0 = len(gcs.texts)
    assert gcs.inject_signal("off") == ACCEPTED
    t_cut = time.monotonic()
    gcs.run_for(2.8)
    assert gcs.inject_signal("ok") == ACCEPTED
    gcs.wait_text("state back", 10, comp=bm.DAEMON, since=texts0)

    def rung(t0, t1):
        return [w for t, w in outputs if t_cut + t0 <= t <= t_cut + t1]
    for window, want in [((0.3, 1.5), 1.0), ((2.5, 2.7), 0.9)]:
        ws = rung(*window)
        assert len(ws) >= 3, (window, len(ws))
        for w in ws:
            assert w[1] == 0.0 and w[3] == 0.0, w  # motors 2 and 4 off
            assert abs(w[0] - w[2]) < 1e-3 * w[0], w  # zero pitch torque
            u = rho * (w[0] ** 2 + w[2] ** 2) / weight
            assert abs(u - want) < 0.01, (window, u, w)
    texts = [t for _, c, _, t in gcs.texts[texts0:] if c == bm.DAEMON]
    assert texts.count("state stale: hover thrust") == 1, texts
    assert texts.count("state stale: slow descent") == 1, texts


def send_raw(gcs, system, comp, msg, to=bm.SITL):
    """Sends `msg` to the address of 1/`to`, whatever system and component it is addressed to."""
    gcs.sock.sendto(msg.pack(gcs.mav), gcs.addresses[(bm.VEHICLE_SYSTEM, to)])


def acks_since(gcs, n, command):
    return [(c, a.result) for c, a in gcs.acks[n:] if a.command == command]


def test_unsupported_commands_and_target_filtering(rig):
    rig.start(sitl=["--scenario", HOVER, *LOCKSTEP], daemon=LOCKSTEP)
    gcs = rig.gcs
    start_hovering(gcs)
    takeoff = bm.mavlink.MAV_CMD_NAV_TAKEOFF
    inject = bm.mavlink.MAV_CMD_INJECT_FAILURE

    # A command neither models: UNSUPPORTED from the one addressed.
    assert gcs.command_long(bm.SITL, takeoff, []).result == UNSUPPORTED
    assert gcs.command_long(bm.DAEMON, takeoff, []).result == UNSUPPORTED

    # Addressed to another system or component: ignored (no ACK, no failure).
    n = len(gcs.acks)
    for system, comp in [(2, bm.SITL), (bm.VEHICLE_SYSTEM, 50), (2, 0)]:
        msg = gcs.mav.command_long_encode(system, comp, inject, 0, bm.UNIT_MOTOR,
                                          bm.FAILURE_TYPES["off"], 2, 0, 0, 0, 0)
        send_raw(gcs, system, comp, msg)
    gcs.wait_vehicle_time(gcs.t + 1.0, 20)
    assert acks_since(gcs, n, inject) == [], gcs.acks[n:]
    assert (bm.DAEMON, "detect_s") not in gcs.floats
    assert (bm.SITL, "fail_s") not in gcs.floats
    assert gcs.daemon_mode() == bm.NOMINAL

    # Broadcast (0/0) reaches the sitl: FAILURE_TYPE_OK on motor 1 changes nothing, ACCEPTED.
    n = len(gcs.acks)
    msg = gcs.mav.command_long_encode(0, 0, inject, 0, bm.UNIT_MOTOR, bm.FAILURE_TYPES["ok"], 1,
                                      0, 0, 0, 0)
    send_raw(gcs, 0, 0, msg)
    gcs.wait_for(lambda: acks_since(gcs, n, inject), 5, "an ACK to the broadcast")
    assert acks_since(gcs, n, inject) == [(bm.SITL, ACCEPTED)], gcs.acks[n:]

    # SET_POSITION_TARGET_LOCAL_NED for another system or component does not move the vehicle;
    # the same addressed to the daemon does.
    x0, y0, z0 = gcs.position()
    t_ms = int(gcs.t * 1000)
    for system, comp in [(2, bm.DAEMON), (bm.VEHICLE_SYSTEM, bm.SITL)]:
        msg = gcs.mav.set_position_target_local_ned_encode(
            t_ms, system, comp, bm.mavlink.MAV_FRAME_LOCAL_NED, bm.POSITION_ONLY,
            x0 + 5, y0, z0, 0, 0, 0, 0, 0, 0, 0, 0)
        send_raw(gcs, system, comp, msg, to=bm.DAEMON)
    gcs.wait_vehicle_time(gcs.t + 2.0, 20)
    assert abs(gcs.position()[0] - x0) < 0.1, (x0, gcs.position())
    gcs.set_position(x0 + 5, y0, z0)
    gcs.wait_for(lambda: gcs.position()[0] > x0 + 1.0, 20, "the vehicle to move north")


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_tlog_is_flushed_on_signal_and_reads_back(rig, tmp_path, sig):
    """README: every frame sent and received, stamped with wall-clock UNIX µs, flushed at least
    once a second and on SIGINT/SIGTERM. In real time the daemon sends 100 actuator commands a
    second, so a tlog flushed on the signal ends right before it; the once-a-second flush alone
    would lose up to a second, and without the signal handler the exit status is the signal's."""
    tlog = tmp_path / "daemon.tlog"
    t_start = time.time()
    rig.start(sitl=["--scenario", HOVER], daemon=["--tlog", tlog])
    gcs = rig.gcs
    start_hovering(gcs, settle_s=1.5)
    daemon = rig.programs["daemon"]
    t_signal = time.time()
    daemon.proc.send_signal(sig)
    assert daemon.wait(5) == 0
    t_exit = time.time()

    log = bm.mavutil.mavlink_connection(str(tlog), dialect="common")
    seen = {}
    stamps = []
    try:
        while (m := log.recv_match()) is not None:
            if m.get_type() == "BAD_DATA":
                continue
            stamps.append(m._timestamp)
            key = (m.get_srcComponent(), m.get_type())
            seen[key] = seen.get(key, 0) + 1
    finally:
        log.close()
    assert stamps, "empty tlog"
    assert stamps == sorted(stamps), "tlog stamps go backwards"
    assert t_start - 1 <= stamps[0] and stamps[-1] <= t_exit + 1, (t_start, stamps[0], stamps[-1])
    # Sent by the daemon and received from the sitl, both in the log.
    assert seen.get((bm.DAEMON, "HIL_ACTUATOR_CONTROLS"), 0) >= 100, seen
    assert seen.get((bm.DAEMON, "HEARTBEAT"), 0) >= 1, seen
    assert seen.get((bm.SITL, "ODOMETRY"), 0) >= 100, seen
    # 0.3 s: well inside the 1 s a periodic flush alone could lose, with room for scheduling.
    tail = t_signal - stamps[-1]
    assert tail < 0.3, f"the tlog ends {tail:.3f} s before the signal"
