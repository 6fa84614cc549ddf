#!/usr/bin/env python3
"""Fly one failure scenario against running `birotor sitl` and `birotor daemon`, and report it.

Steps: wait for both heartbeats and the daemon's NOMINAL mode; optionally send the daemon a
position target (--move N E D, NED metres: the daemon flies there at <= 3 m/s); wait --after
seconds of vehicle time, and then, with --at-speed V, until the vehicle's speed reaches V m/s;
inject the motor failure; wait for the daemon's LANDED mode and the touchdown report.

Reported (vehicle time throughout; JSON on stdout with --json):
  speed_at_failure_m_s, position_at_failure_ned_m
                       the sitl's LOCAL_POSITION_NED last stamped at or before fail_s (the
                       vehicle flies on while this script reads, faster than real time in
                       lockstep, so what it saw when it sent the injection is older)
  detection_latency_s  detect_s (daemon) - fail_s (sitl)
  landing_error_m      horizontal distance between the sitl's touchdown point (td_n, td_e)
                       and the daemon's planned one (land_n, land_e); null if the daemon
                       terminated before it planned one
  touchdown_vz_m_s     the sitl's td_vz (vertical speed at touchdown, + down)
  max_alt_loss_m       the largest drop below the failure altitude within --sag-window
                       seconds after the failure
  status_texts         every STATUSTEXT seen, with its component
Exit status 0 if the vehicle landed (daemon LANDED), 1 otherwise.
"""
import argparse
import json
import math
import sys
import time

import birotor_mav as bm


class ScenarioError(RuntimeError):
    pass


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0],
                                epilog=__doc__.split("\n", 2)[2],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    bm.add_gcs_argument(p)
    p.add_argument("--move", type=float, nargs=3, metavar=("N", "E", "D"),
                   help="position target for the daemon before the failure, NED m")
    p.add_argument("--motor", type=int, default=2, help="motor to fail, 1-4 (default %(default)s)")
    p.add_argument("--type", choices=["off", "prop"], default="off",
                   help="off: motor stopped; prop: propeller lost (default %(default)s)")
    p.add_argument("--after", type=float, default=1.0,
                   help="vehicle seconds to wait (after the move) before the failure "
                        "(default %(default)s)")
    p.add_argument("--at-speed", type=float, default=None, metavar="V",
                   help="then also wait until the vehicle's speed is at least V m/s")
    p.add_argument("--sag-window", type=float, default=1.0,
                   help="vehicle seconds after the failure over which the altitude loss is "
                        "measured (default %(default)s)")
    p.add_argument("--timeout", type=float, default=120.0,
                   help="wall-clock seconds for the whole scenario (default %(default)s)")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    return p.parse_args(argv)


def state_at(track, t):
    """(speed m/s, NED position) of the last track row stamped at or before `t`, or None."""
    before = [row for row in track if row[0] <= t]
    if not before:
        return None
    row = before[-1]
    return math.sqrt(sum(v * v for v in row[4:7])), list(row[1:4])


def max_alt_loss(track, fail_s, window):
    """Largest drop (m, + = lower) below the altitude at `fail_s`, over [fail_s, fail_s+window]."""
    at_failure = state_at(track, fail_s)
    if at_failure is None:
        return None
    z_fail = at_failure[1][2]
    after = [row[3] - z_fail for row in track if fail_s <= row[0] <= fail_s + window]
    return max([0.0] + after)


def run(gcs, move=None, motor=2, kind="off", after=1.0, at_speed=None, sag_window=1.0,
        timeout=120.0):
    """Flies the scenario on an open `Gcs` and returns the report (a dict)."""
    deadline = time.monotonic() + timeout

    def left():
        return max(0.1, deadline - time.monotonic())

    gcs.wait_heartbeats(timeout=min(15.0, left()))
    gcs.wait_mode(bm.NOMINAL, left())
    gcs.wait_for(lambda: gcs.t is not None, left(), "the vehicle's LOCAL_POSITION_NED")
    if move:
        gcs.set_position(*move)
    gcs.wait_vehicle_time(gcs.t + after, left())
    if at_speed is not None:
        gcs.wait_for(lambda: gcs.speed() >= at_speed, left(), f"speed >= {at_speed} m/s")
    for comp, name in [(bm.SITL, "fail_s"), (bm.SITL, "td_vz"), (bm.SITL, "td_n"),
                       (bm.SITL, "td_e"), (bm.DAEMON, "detect_s"), (bm.DAEMON, "land_n"),
                       (bm.DAEMON, "land_e")]:
        gcs.floats.pop((comp, name), None)

    result = gcs.inject_motor(motor, kind)
    if result != bm.mavlink.MAV_RESULT_ACCEPTED:
        raise ScenarioError(f"injection of motor {motor} {kind}: {bm.result_name(result)}")
    fail_s = gcs.wait_float(bm.SITL, "fail_s", left())
    detect_s = gcs.wait_float(bm.DAEMON, "detect_s", left())
    mode = gcs.wait_mode((bm.LANDED, bm.TERMINATED), left())
    if mode == bm.TERMINATED:
        # Cut before any landing was planned (the safety monitor, during the recovery): no plan
        # to wait for, only the fall's touchdown.
        land = [gcs.floats.get((bm.DAEMON, n), (None,))[0] for n in ("land_n", "land_e")]
    else:
        land = [gcs.wait_float(bm.DAEMON, n, left()) for n in ("land_n", "land_e")]
    td_vz = gcs.wait_float(bm.SITL, "td_vz", left())
    td = [gcs.wait_float(bm.SITL, n, left()) for n in ("td_n", "td_e")]
    # Let the track cover the sag window (it is long over by touchdown, normally).
    gcs.wait_vehicle_time(fail_s + sag_window, left())
    at_failure = state_at(gcs.track, fail_s)
    if at_failure is None:
        raise ScenarioError(f"no LOCAL_POSITION_NED at or before the failure at {fail_s:.3f} s")
    speed, position = at_failure

    return {
        "landed": mode == bm.LANDED,
        "final_mode": bm.mode_name(mode),
        "motor": motor,
        "type": kind,
        "speed_at_failure_m_s": speed,
        "position_at_failure_ned_m": position,
        "fail_s": fail_s,
        "detect_s": detect_s,
        "detection_latency_s": detect_s - fail_s,
        "planned_landing_ned_m": land,
        "touchdown_ned_m": td,
        "landing_error_m": (None if None in land
                            else math.hypot(td[0] - land[0], td[1] - land[1])),
        "touchdown_vz_m_s": td_vz,
        "max_alt_loss_m": max_alt_loss(gcs.track, fail_s, sag_window),
        "status_texts": [{"t": t, "component": bm.component_name(c), "severity": s, "text": x}
                         for t, c, s, x in gcs.texts],
    }


def print_report(r, out=sys.stdout):
    p = r["planned_landing_ned_m"]
    d = r["touchdown_ned_m"]
    print(f"motor {r['motor']} {r['type']} at {r['fail_s']:.3f} s, "
          f"{r['speed_at_failure_m_s']:.2f} m/s", file=out)
    print(f"detected at {r['detect_s']:.3f} s: latency {r['detection_latency_s'] * 1000:.0f} ms",
          file=out)
    print(f"final mode {r['final_mode']}", file=out)
    if r["landing_error_m"] is None:
        print(f"no landing planned; touchdown ({d[0]:.3f}, {d[1]:.3f})", file=out)
    else:
        print(f"planned landing ({p[0]:.3f}, {p[1]:.3f}), touchdown ({d[0]:.3f}, {d[1]:.3f}): "
              f"error {r['landing_error_m']:.3f} m", file=out)
    print(f"touchdown vertical speed {r['touchdown_vz_m_s']:.3f} m/s", file=out)
    if r["max_alt_loss_m"] is not None:
        print(f"max altitude loss after the failure {r['max_alt_loss_m']:.3f} m", file=out)
    for s in r["status_texts"]:
        t = "-" if s["t"] is None else f"{s['t']:.2f}"
        print(f"  {t:>7} {s['component']:>6}: {s['text']}", file=out)


def main(argv=None):
    args = parse_args(argv)
    gcs = bm.gcs_from_args(args)
    try:
        report = run(gcs, move=args.move, motor=args.motor, kind=args.type, after=args.after,
                     at_speed=args.at_speed, sag_window=args.sag_window, timeout=args.timeout)
    except (bm.Timeout, ScenarioError) as e:
        print(e, file=sys.stderr)
        return 1
    finally:
        gcs.close()
    if args.json:
        json.dump(report, sys.stdout, indent=2)
        print()
    else:
        print_report(report)
    return 0 if report["landed"] else 1


if __name__ == "__main__":
    sys.exit(main())
