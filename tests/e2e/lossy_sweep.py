#!/usr/bin/env python3
"""The 50 %-loss figures of the README ("Time and trust"): real-time SITL and daemon through a
seeded lossy proxy, one motor off after 5 s of hover, for each (motor, seed) given.

    MAVLINK20=1 .venv/bin/python tests/e2e/lossy_sweep.py --drop 0.5 2:2 1:3 3:4 4:5 2:1
"""
import argparse
import os
import pathlib
import sys
import tempfile

os.environ["MAVLINK20"] = "1"
HERE = pathlib.Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parents[1] / "sitl"))

import conftest  # noqa: E402
import fly_scenario  # noqa: E402


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--drop", type=float, default=0.5)
    p.add_argument("runs", nargs="+", metavar="MOTOR:SEED")
    a = p.parse_args()
    for run in a.runs:
        motor, seed = map(int, run.split(":"))
        rig = conftest.Rig(pathlib.Path(tempfile.mkdtemp()))
        try:
            rig.start(sitl=["--scenario", conftest.HOVER], daemon=[],
                      proxy=dict(drop=a.drop, seed=seed))
            r = fly_scenario.run(rig.gcs, motor=motor, kind="off", after=5.0, timeout=120)
            print(f"motor {motor} seed {seed}: {r['final_mode']}, landing error "
                  f"{r['landing_error_m']:.3f} m, touchdown {r['touchdown_vz_m_s']:.2f} m/s, "
                  f"detection {r['detection_latency_s'] * 1000:.0f} ms, proxy {rig.proxy.counts}",
                  flush=True)
        finally:
            rig.close()


if __name__ == "__main__":
    main()
