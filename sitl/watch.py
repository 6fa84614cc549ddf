#!/usr/bin/env python3
"""Watch the sitl and the daemon: mode changes, status texts and counters as they change.

Prints one line per event, prefixed with the vehicle time (s):
  - each component's HEARTBEAT custom_mode / system_status when it changes (the daemon's
    custom_mode is its mode: WAITING, NOMINAL, EMERGENCY, LANDED, TERMINATED),
  - every STATUSTEXT, with the component that sent it,
  - NAMED_VALUE_INT counters (rx_garbage, st_stale, ...) and NAMED_VALUE_FLOAT values
    (fail_s, detect_s, land_n, td_vz, ...) when their value changes.
Runs until Ctrl-C, or for --duration seconds.
"""
import argparse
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
    return p.parse_args(argv)


class Watcher:
    def __init__(self, gcs, out=sys.stdout):
        self.gcs = gcs
        self.out = out
        self.modes = {}
        self.counters = {}
        self.values = {}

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
        elif kind == "NAMED_VALUE_FLOAT":
            key = (comp, msg.name)
            if self.values.get(key) != msg.value:
                self.values[key] = msg.value
                self.line(comp, f"{msg.name} = {msg.value:.4f} (at {msg.time_boot_ms / 1000:.3f} s)")


def main(argv=None):
    args = parse_args(argv)
    gcs = bm.gcs_from_args(args)
    gcs.listeners.append(Watcher(gcs))
    try:
        if args.duration is None:
            while True:
                gcs.pump(1.0)
        else:
            gcs.run_for(args.duration)
    except KeyboardInterrupt:
        pass
    finally:
        gcs.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
