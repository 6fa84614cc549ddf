"""Issue 9 over the wire: a propeller lost mid-manoeuvre, on each motor, lands inside the safety
monitor's fence with a soft touchdown. The daemon's quadrotor speed limit is 1.5 m/s (`--set`),
the defaults otherwise (recovery, primary-axis landing, safety monitor)."""
import math

import pytest

import birotor_mav as bm
import fly_scenario
from conftest import HOVER

LOCKSTEP = ["--lockstep"]
FENCE_M = 10.0  # config/daemon.toml supervisor.safety.fence_radius_m
SPEED = ["--set", "quad.max_speed_m_s=1.5"]


def fly(rig, motor, move, after, climb_first=None, at_speed=None):
    # Lockstep outruns this script, so each test times its failure by the vehicle's speed, not
    # by a delay after the target was sent (which the daemon may take seconds of vehicle time
    # later); the speed asserted is the sitl's own at the failure.
    rig.start(sitl=["--scenario", HOVER, *LOCKSTEP], daemon=[*SPEED, *LOCKSTEP])
    gcs = rig.gcs
    if climb_first is not None:
        # Up first, then the manoeuvre starts from there.
        gcs.wait_heartbeats()
        gcs.wait_mode(bm.NOMINAL, 30)
        gcs.wait_for(lambda: gcs.t is not None, 30, "the vehicle's LOCAL_POSITION_NED")
        x, y, _ = gcs.position()
        gcs.set_position(x, y, -climb_first)
        gcs.wait_for(lambda: abs(gcs.position()[2] + climb_first) < 0.2 and gcs.speed() < 0.2,
                     60, f"at {climb_first} m")
    r = fly_scenario.run(gcs, move=move, motor=motor, kind="prop", after=after,
                         at_speed=at_speed, timeout=120)
    return r


def assert_inside_and_soft(r):
    assert r["landed"], f"final mode {r['final_mode']}: {r['status_texts'][-8:]}"
    fx, fy, _ = r["position_at_failure_ned_m"]
    tx, ty = r["touchdown_ned_m"]
    assert math.hypot(tx - fx, ty - fy) < FENCE_M, r
    assert abs(r["touchdown_vz_m_s"]) < 0.8, r
    assert any("recovered" in s["text"] for s in r["status_texts"] if s["component"] == "daemon"), \
        r["status_texts"]


@pytest.mark.parametrize("motor", [1, 2, 3, 4])
def test_prop_lost_accelerating_diagonally(rig, motor):
    # 10 m away diagonally, failing once past 1 m/s: accelerating toward (or just at) the
    # 1.5 m/s limit, tilted.
    r = fly(rig, motor, move=(7.07, 7.07, -4.0), after=0.3, at_speed=1.0)
    assert r["speed_at_failure_m_s"] > 0.8, r
    assert_inside_and_soft(r)


@pytest.mark.parametrize("motor", [1, 2, 3, 4])
def test_prop_lost_climbing(rig, motor):
    r = fly(rig, motor, move=(0.0, 0.0, -14.0), after=0.5, at_speed=1.2)
    assert r["speed_at_failure_m_s"] > 1.0, r  # climbing
    assert_inside_and_soft(r)


@pytest.mark.parametrize("motor", [1, 2, 3, 4])
def test_prop_lost_descending(rig, motor):
    r = fly(rig, motor, move=(0.0, 0.0, -2.0), after=0.5, climb_first=12.0, at_speed=1.2)
    assert r["speed_at_failure_m_s"] > 1.0, r  # descending
    assert_inside_and_soft(r)
