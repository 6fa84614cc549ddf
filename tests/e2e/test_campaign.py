"""`birotor campaign`: runs.parquet read back with pyarrow agrees with summary.json."""
import json
import subprocess

import pyarrow.parquet as pq

from conftest import BIROTOR, ROOT


def test_runs_parquet_reads_with_pyarrow_and_matches_the_summary(tmp_path):
    out = tmp_path / "c"
    subprocess.run([str(BIROTOR), "campaign", "--spec", "config/campaign.toml", "--runs", "40",
                    "--seed", "3", "--out", str(out)], cwd=ROOT, check=True,
                   stdout=subprocess.DEVNULL, timeout=600)
    table = pq.read_table(out / "runs.parquet")
    summary = json.loads((out / "summary.json").read_text())
    rows = table.to_pylist()
    assert len(rows) == summary["runs"] == 40
    assert [r["index"] for r in rows] == list(range(40))
    for col in ["motor", "kind", "failure_after_s", "wind_m_s", "mismatch_mass", "start_m_2",
                "outcome", "detection_latency_ms", "landing_error_m", "noise_seed", "wall_us"]:
        assert col in table.column_names, col
    outcomes = [r["outcome"] for r in rows]
    for key, name in [("landed", "landed"), ("crashed", "crashed"),
                      ("terminated", "terminated"), ("fly_aways", "fly_away")]:
        assert outcomes.count(name) == summary[key], key
    assert sum(r["timeout"] for r in rows) == summary["timeouts"]
    assert sum(r["false_alarm"] for r in rows) == summary["false_alarms"]
    # Landing figures exist exactly for landed runs (nulls elsewhere).
    assert all((r["landing_error_m"] is not None) == (r["outcome"] == "landed") for r in rows)
    lat = sorted(r["detection_latency_ms"] for r in rows if r["detection_latency_ms"] is not None)
    if lat:
        assert lat[-1] == summary["detection_latency_ms"]["max"]
    assert {r["kind"] for r in rows} <= {"off", "prop"}
