#!/usr/bin/env python3
"""Inject (or clear) a failure in `birotor sitl` with MAV_CMD_INJECT_FAILURE and print the ACK.

Examples:
  inject_failure.py --motor 2 --type off      # motor 2 stops
  inject_failure.py --motor 3 --type prop     # motor 3 loses its propeller (FAILURE_TYPE_WRONG)
  inject_failure.py --motor 1 --type partial  # a damaged propeller keeping SIM_PARTIAL_K of its
                                              # thrust (FAILURE_TYPE_SLOW)
  inject_failure.py --motor 2 --type ok       # clear
  inject_failure.py --signal off              # cut the vehicle's state stream to the daemon
  inject_failure.py --signal ok               # restore it

Exit status 0 if the sitl answered ACCEPTED, 1 otherwise.
"""
import argparse
import sys

import birotor_mav as bm


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0],
                                epilog=__doc__.split("\n", 2)[2],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    bm.add_gcs_argument(p)
    what = p.add_mutually_exclusive_group(required=True)
    what.add_argument("--motor", type=int, metavar="N",
                      help="motor 1-4 (0 = all): FAILURE_UNIT_SYSTEM_MOTOR, with --type")
    what.add_argument("--signal", choices=["off", "ok"],
                      help="FAILURE_UNIT_SYSTEM_MAVLINK_SIGNAL: off cuts the state stream, ok "
                           "restores it")
    p.add_argument("--type", choices=sorted(bm.FAILURE_TYPES), default="off",
                   help="with --motor: off (stopped), prop (propeller lost), ok (clear); "
                        "default %(default)s")
    p.add_argument("--timeout", type=float, default=10.0,
                   help="seconds to wait for the sitl's heartbeat and ACK (default %(default)s)")
    return p.parse_args(argv)


def main(argv=None):
    args = parse_args(argv)
    gcs = bm.gcs_from_args(args)
    try:
        gcs.wait_heartbeats((bm.SITL,), timeout=args.timeout)
        if args.signal:
            result = gcs.inject_signal(args.signal)
            what = f"signal {args.signal}"
        else:
            result = gcs.inject_motor(args.motor, args.type)
            what = f"motor {args.motor} {args.type}"
    except bm.Timeout as e:
        print(e, file=sys.stderr)
        return 1
    finally:
        gcs.close()
    print(f"{what}: {bm.result_name(result)}")
    return 0 if result == bm.mavlink.MAV_RESULT_ACCEPTED else 1


if __name__ == "__main__":
    sys.exit(main())
