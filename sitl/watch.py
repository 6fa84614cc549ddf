#!/usr/bin/env python3
"""Watch the sitl and the daemon: mode changes, status texts and counters as they change.

Prints one line per event, prefixed with the vehicle time (s):
  - each component's HEARTBEAT custom_mode / system_status when it changes (the daemon's
    custom_mode is its mode: WAITING, NOMINAL, EMERGENCY, LANDED, TERMINATED),
  - every STATUSTEXT, with the component that sent it,
  - NAMED_VALUE_INT counters (rx_garbage, st_stale, ...) and NAMED_VALUE_FLOAT values
    (fail_s, detect_s, land_n, td_vz, ...) when their value changes.
With --live S, also a status line every S seconds of wall time, the operator's view of an
emergency:
  t  MODE  alt A m  tilt T deg  spin R rad/s  rotors w1 w2 w3 w4 rad/s  counters ...
(altitude and tilt from the sitl's LOCAL_POSITION_NED and ATTITUDE, the spin is its body yaw
rate, the rotor speeds the daemon's ACTUATOR_OUTPUT_STATUS, the counters the daemon's non-zero
NAMED_VALUE_INT counters of trouble, as in "Time and trust" of the README).
Runs until Ctrl-C, or for --duration seconds.
"""
import argparse
import math
import sys
import time

import birotor_mav as bm


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0],
                                epilog=__doc__.split("\n", 2)[2],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    bm.add_gcs_argument(p)
    p.add_argument("--duration", type=float, default=None,
                   help="stop after this many seconds of wall time (default: run until Ctrl-C)")
    p.add_argument("--live", type=float, default=0.0, metavar="S",
                   help="print a status line every S seconds of wall time (default: off)")
    return p.parse_args(argv)


# Counters that count normal traffic; the status line shows the others when non-zero.
ROUTINE = {"st_ok", "esc_ok", "st_part", "rx_other", "peer_lock", "cmd_ok", "prm_read", "prm_set"}


class Watcher:
    def __init__(self, gcs, out=sys.stdout):
        self.gcs = gcs
        self.out = out
        self.modes = {}
        self.counters = {}
        self.values = {}
        self.attitude = None  # the sitl's latest ATTITUDE
        self.rotors = None  # the daemon's latest ACTUATOR_OUTPUT_STATUS speeds, rad/s

    def status(self):
        """One line: mode, altitude, tilt, spin, rotor speeds, the trouble counters."""
        g = self.gcs
        t = "      -" if g.t is None else f"{g.t:7.2f}"
        mode = bm.mode_name(g.daemon_mode()) if g.daemon_mode() is not None else "-"
        parts = [t, f"{mode:<10}"]
        pos = g.position()
        parts.append("alt    -  " if pos is None else f"alt {-pos[2]:6.2f} m")
        if self.attitude is not None:
            a = self.attitude
            tilt = math.degrees(math.acos(max(-1.0, min(1.0, math.cos(a.roll) * math.cos(a.pitch)))))
            parts.append(f"tilt {tilt:5.1f} deg  spin {a.yawspeed:+6.2f} rad/s")
        if self.rotors is not None:
            parts.append("rotors " + " ".join(f"{w:4.0f}" for w in self.rotors) + " rad/s")
        trouble = [f"{name}={v}" for (comp, name), v in sorted(self.counters.items())
                   if comp == bm.DAEMON and v and name not in ROUTINE]
        if trouble:
            parts.append(" ".join(trouble))
        return "  ".join(parts)

    def line(self, comp, text):
        t = "      -" if self.gcs.t is None else f"{self.gcs.t:7.2f}"
        print(f"{t} {bm.component_name(comp):>6}: {text}", file=self.out, flush=True)

    def __call__(self, msg, comp):
        kind = msg.get_type()
        if kind == "HEARTBEAT":
            mode = (msg.custom_mode, msg.system_status)
            if self.modes.get(comp) != mode:
                self.modes[comp] = mode
                shown = (f"mode {bm.mode_name(msg.custom_mode)}" if comp == bm.DAEMON
                         else f"custom_mode {msg.custom_mode}")
                self.line(comp, f"{shown}, {bm.state_name(msg.system_status)}")
        elif kind == "STATUSTEXT":
            severity = bm.mavlink.enums["MAV_SEVERITY"][msg.severity].name.replace(
                "MAV_SEVERITY_", "") if msg.severity in bm.mavlink.enums["MAV_SEVERITY"] else msg.severity
            self.line(comp, f"[{severity}] {msg.text}")
        elif kind == "NAMED_VALUE_INT":
            key = (comp, msg.name)
            if self.counters.get(key) != msg.value:
                self.counters[key] = msg.value
                self.line(comp, f"{msg.name} = {msg.value}")
        elif kind == "ATTITUDE" and comp == bm.SITL:
            self.attitude = msg
        elif kind == "ACTUATOR_OUTPUT_STATUS" and comp == bm.DAEMON:
            self.rotors = list(msg.actuator[:4])
        elif kind == "NAMED_VALUE_FLOAT":
            key = (comp, msg.name)
            if self.values.get(key) != msg.value:
                self.values[key] = msg.value
                self.line(comp, f"{msg.name} = {msg.value:.4f} (at {msg.time_boot_ms / 1000:.3f} s)")


def main(argv=None):
    args = parse_args(argv)
    gcs = bm.gcs_from_args(args)
    watcher = Watcher(gcs)
    gcs.listeners.append(watcher)
    end = None if args.duration is None else time.monotonic() + args.duration
    next_line = time.monotonic() + args.live
    try:
        while end is None or time.monotonic() < end:
            gcs.pump(0.1 if args.live > 0 else 1.0)
            if args.live > 0 and time.monotonic() >= next_line:
                next_line += args.live
                print(watcher.status(), flush=True)
    except KeyboardInterrupt:
        pass
    finally:
        gcs.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
