"""End to end, issue 10: a damaged propeller injected over MAVLink into the SITL
(MAV_CMD_INJECT_FAILURE, FAILURE_TYPE_SLOW, the fraction it keeps set by the SITL's parameter
SIM_PARTIAL_K) is judged a partial failure: the daemon reports DEGRADED (HEARTBEAT custom_mode 5,
system_status MAV_STATE_CRITICAL), stays a quadrotor (never EMERGENCY) and lands it."""
import birotor_mav as bm
from conftest import HOVER
from test_gcs import param_value

ACCEPTED = bm.mavlink.MAV_RESULT_ACCEPTED


def daemon_modes(gcs, since=0):
    return [(mode, status) for _, comp, mode, status in gcs.modes[since:] if comp == bm.DAEMON]


def test_a_damaged_propeller_is_flown_degraded_to_a_quadrotor_landing(rig):
    # Real time (HEARTBEATs come at 1 Hz of wall time; the quadrotor's landing from 4 m at
    # 0.5 m/s takes about 8 s, so DEGRADED is seen several times).
    rig.start(sitl=["--scenario", HOVER], daemon=[])
    gcs = rig.gcs
    gcs.wait_heartbeats()
    gcs.wait_mode(bm.NOMINAL, 30)
    gcs.wait_for(lambda: gcs.t is not None, 30, "the vehicle's LOCAL_POSITION_NED")
    gcs.wait_vehicle_time(gcs.t + 1.0, 30)
    wait = param_value(gcs, "SIM_PARTIAL_K", comp=bm.SITL)
    gcs.send(bm.SITL, gcs.mav.param_set_encode(1, bm.SITL, b"SIM_PARTIAL_K", 0.4,
                                               bm.mavlink.MAV_PARAM_TYPE_REAL32))
    assert abs(wait().param_value - 0.4) < 1e-6
    n = len(gcs.modes)
    assert gcs.inject_motor(2, "partial") == ACCEPTED
    gcs.wait_mode(bm.DEGRADED, 10)
    assert (bm.DEGRADED, bm.mavlink.MAV_STATE_CRITICAL) in daemon_modes(gcs, n), \
        daemon_modes(gcs, n)
    gcs.wait_text("motor 2 damaged", 5, comp=bm.DAEMON)
    gcs.wait_mode(bm.LANDED, 60)
    modes = [m for m, _ in daemon_modes(gcs, n)]
    assert bm.EMERGENCY not in modes, modes
    assert modes[-1] == bm.LANDED, modes
    texts = [t for _, comp, _, t in gcs.texts if comp == bm.DAEMON]
    damaged = [t for t in texts if "damaged" in t]
    assert damaged and damaged[0].endswith("% thrust: quad landing"), texts
    assert "motor 2 detected by" in " | ".join(texts), texts
    assert not [t for t in texts if " failed" in t or "birotor" in t], texts
