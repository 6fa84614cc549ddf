//! `birotor campaign`: determinism across --jobs and shards (flags, Slurm and Kubernetes
//! environments), merge equal to the single-process run, a worst case replayed bit-identically,
//! and a smoke campaign whose summary must be consistent (not a success rate).
use birotor::sim::campaign::summary::Summary;
use birotor::sim::campaign::table::{self, Row};
use std::path::{Path, PathBuf};
use std::process::Command;

const BIN: &str = env!("CARGO_BIN_EXE_birotor");

fn campaign(spec: &str, runs: u64, out: &Path, extra: &[&str], env: &[(&str, String)]) {
    let mut c = Command::new(BIN);
    c.args([
        "campaign",
        "--spec",
        spec,
        "--runs",
        &runs.to_string(),
        "--seed",
        "7",
    ])
    .arg("--out")
    .arg(out)
    .args(extra);
    for (k, v) in env {
        c.env(k, v);
    }
    for k in ["SLURM_ARRAY_TASK_ID", "JOB_COMPLETION_INDEX"] {
        if !env.iter().any(|(e, _)| e == &k) {
            c.env_remove(k);
        }
    }
    let o = c.output().expect("birotor campaign");
    assert!(
        o.status.success(),
        "{}\n{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
}

/// The rows with the timing column cleared.
fn rows(dir: &Path) -> Vec<Row> {
    let mut r = table::read(&dir.join("runs.parquet")).expect("runs.parquet");
    for x in &mut r {
        x.wall_us = 0;
    }
    r
}

fn summary(dir: &Path) -> Summary {
    serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).expect("summary"))
        .expect("summary.json")
}

fn merge(dirs: &[PathBuf], out: &Path) {
    let o = Command::new(BIN)
        .args(["campaign", "merge"])
        .args(dirs)
        .arg("--out")
        .arg(out)
        .output()
        .expect("merge");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

const SPEC: &str = "config/campaign.toml";
const RUNS: u64 = 24;

#[test]
fn the_same_seed_gives_the_same_rows_whatever_the_jobs_and_shards() {
    let t = tempfile::tempdir().expect("tempdir");
    let one = t.path().join("one");
    campaign(SPEC, RUNS, &one, &["--jobs", "1"], &[]);
    let two = t.path().join("two");
    campaign(SPEC, RUNS, &two, &["--jobs", "2"], &[]);
    let single = rows(&one);
    assert_eq!(single.len(), RUNS as usize);
    assert!(single
        .windows(2)
        .all(|w| w[0].inputs.index + 1 == w[1].inputs.index));
    assert_eq!(single, rows(&two));

    // Four shards by flag, each its own --out, merged: the single run's rows in index order.
    let dirs: Vec<PathBuf> = (0..4).map(|i| t.path().join(format!("s{i}"))).collect();
    for (i, d) in dirs.iter().enumerate() {
        campaign(
            SPEC,
            RUNS,
            d,
            &["--shard", &format!("{i}/4"), "--jobs", "1"],
            &[],
        );
        assert_eq!(rows(d).len(), RUNS as usize / 4);
    }
    let merged = t.path().join("merged");
    merge(&dirs, &merged);
    assert_eq!(rows(&merged), single);
    let (a, b) = (summary(&one), summary(&merged));
    assert_eq!(
        (a.landed, a.crashed, a.fly_aways),
        (b.landed, b.crashed, b.fly_aways)
    );
    assert_eq!(a.detection_latency_ms, b.detection_latency_ms);
}

#[test]
fn four_cluster_shard_processes_then_merge() {
    // Slurm job array 3..6 and a Kubernetes Indexed Job of 4, all four processes at once.
    let t = tempfile::tempdir().expect("tempdir");
    let single = t.path().join("single");
    campaign(SPEC, RUNS, &single, &[], &[]);
    let want = rows(&single);
    for cluster in ["slurm", "k8s"] {
        let dirs: Vec<PathBuf> = (0..4)
            .map(|i| t.path().join(format!("{cluster}{i}")))
            .collect();
        let children: Vec<_> = dirs
            .iter()
            .enumerate()
            .map(|(i, d)| {
                let mut c = Command::new(BIN);
                c.args(["campaign", "--spec", SPEC, "--runs", &RUNS.to_string()])
                    .args(["--seed", "7", "--jobs", "1", "--out"])
                    .arg(d)
                    .env_remove("SLURM_ARRAY_TASK_ID")
                    .env_remove("JOB_COMPLETION_INDEX");
                if cluster == "slurm" {
                    c.env("SLURM_ARRAY_TASK_ID", (3 + i).to_string())
                        .env("SLURM_ARRAY_TASK_MIN", "3")
                        .env("SLURM_ARRAY_TASK_COUNT", "4");
                } else {
                    c.env("JOB_COMPLETION_INDEX", i.to_string())
                        .args(["--shard-count", "4"]);
                }
                c.spawn().expect("spawn")
            })
            .collect();
        for mut ch in children {
            assert!(ch.wait().expect("wait").success());
        }
        for (i, d) in dirs.iter().enumerate() {
            assert_eq!(summary(d).shard, [i as u64, 4], "{cluster}");
        }
        let merged = t.path().join(format!("{cluster}-merged"));
        merge(&dirs, &merged);
        assert_eq!(rows(&merged), want, "{cluster}");
    }
}

#[test]
fn a_worst_case_replays_bit_identically() {
    let t = tempfile::tempdir().expect("tempdir");
    let out = t.path().join("c");
    campaign(SPEC, 8, &out, &["--worst", "3"], &[]);
    let mut files: Vec<PathBuf> = std::fs::read_dir(out.join("worst"))
        .expect("worst/")
        .map(|e| e.expect("entry").path())
        .collect();
    files.sort();
    assert_eq!(files.len(), 3);
    let replay = t.path().join("replay");
    let o = Command::new(BIN)
        .args(["sim", "--scenario"])
        .arg(&files[0])
        .arg("--out")
        .arg(&replay)
        .output()
        .expect("sim");
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success(),
        "{stdout}{}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(stdout.contains("identical"), "{stdout}");
    // And the replayed result is the row's, to the bit.
    let result: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(replay.join("result.json")).expect("json"))
            .expect("result.json");
    let index: u64 = files[0]
        .file_stem()
        .and_then(|s| s.to_str())
        .and_then(|s| s.split("run").nth(1))
        .and_then(|s| s.parse().ok())
        .expect("run index in the file name");
    let row = rows(&out)
        .into_iter()
        .find(|r| r.inputs.index == index)
        .expect("the row");
    assert_eq!(result, serde_json::to_value(row.result).expect("json"));
}

#[test]
fn a_smoke_campaign_has_a_consistent_summary() {
    let t = tempfile::tempdir().expect("tempdir");
    let out = t.path().join("smoke");
    campaign(SPEC, 200, &out, &[], &[]);
    let s = summary(&out);
    assert_eq!(s.runs, 200);
    assert_eq!(
        s.landed + s.crashed + s.terminated + s.fly_aways + s.flying,
        s.runs,
        "{s:?}"
    );
    assert_eq!(s.flying, 0, "every run of campaign.toml has a failure");
    // Every terminated run has its cause, and the causes add up.
    assert_eq!(
        s.terminations.iter().map(|(_, n)| n).sum::<usize>(),
        s.terminated,
        "{:?}",
        s.terminations
    );
    assert!(s.terminations.iter().all(|(k, _)| k != "unknown"));
    assert!(s.timeouts <= s.fly_aways);
    assert!(s.missed_detections <= s.runs && s.false_alarms <= s.runs);
    let [lo, hi] = s.success_rate_ci95;
    assert!(lo <= s.success_rate && s.success_rate <= hi && 0.0 <= lo && hi <= 1.0);
    assert_eq!(s.success_rate, s.landed as f64 / s.runs as f64);
    for p in [
        s.landing_error_m,
        s.touchdown_speed_m_s,
        s.detection_latency_ms,
        s.max_tilt_deg,
    ]
    .into_iter()
    .flatten()
    {
        assert!(p.p50 <= p.p95 && p.p95 <= p.p99 && p.p99 <= p.max, "{p:?}");
    }
    if let Some(p) = s.landing_error_m {
        assert_eq!(p.n, s.landed);
    }
    let r = rows(&out);
    assert_eq!(r.len(), 200);
    // Landed runs only carry the landing figures, and they satisfy the landing rule.
    for x in &r {
        let landed = x.result.outcome.name() == "landed";
        assert_eq!(x.result.touchdown_speed_m_s.is_some(), landed);
        if let Some(v) = x.result.touchdown_speed_m_s {
            assert!(v <= 1.0);
        }
    }
    for f in ["report.md", "spec.toml", "outcomes.png"] {
        assert!(out.join(f).exists(), "{f}");
    }
}

#[test]
fn the_nominal_spec_flies_without_failures() {
    let t = tempfile::tempdir().expect("tempdir");
    let out = t.path().join("nominal");
    campaign("config/campaign-nominal.toml", 4, &out, &[], &[]);
    let s = summary(&out);
    assert_eq!(s.missed_detections, 0);
    assert!(rows(&out).iter().all(|r| r.inputs.motor == 0
        && r.result.detection_latency_ms.is_none()
        && (r.result.flight_s - 62.0).abs() < 0.02
        || r.result.outcome.name() != "flying"));
}

#[test]
fn the_sitl_flies_the_realistic_plant_when_asked() {
    use birotor::sim::plant_model::PlantModel;
    use birotor::sim::vehicle::{SimVehicle, SitlScenario};
    let mut scn =
        SitlScenario::load(Path::new("config/sitl-hover.toml"), &[]).expect("sitl-hover.toml");
    let ideal = SimVehicle::new(&scn);
    assert_eq!(ideal.measured(), ideal.state());
    scn.plant = Some(PlantModel::load(Path::new("config/realistic.toml"), &[]).expect("realistic"));
    let mut v = SimVehicle::new(&scn);
    let w = 540.0;
    let mut ideal = SimVehicle::new(&SitlScenario {
        plant: None,
        ..scn.clone()
    });
    for _ in 0..50 {
        v.advance(&[w; 4]);
        ideal.advance(&[w; 4]);
    }
    // Estimate noise: the state sent differs from the truth by centimetres, not metres.
    let d = (v.measured().position - v.state().position).norm();
    assert!(d > 0.0 && d < 0.5, "{d}");
    assert_eq!(ideal.measured(), ideal.state());
    // Wind and mismatch move the truth itself away from the ideal plant's.
    assert_ne!(v.state().position, ideal.state().position);
    // ESC noise: speeds are no longer the plant's exactly.
    assert_ne!(v.esc().speed_rad_s, *v.plant().rotor_speeds());
}

#[test]
fn the_spec_files_load_and_differ_only_where_they_say() {
    use birotor::sim::campaign::spec::Spec;
    let load = |f: &str| Spec::load(Path::new(f), &[]).unwrap_or_else(|e| panic!("{f}: {e}"));
    let real = load("config/campaign.toml");
    let ideal = load("config/campaign-ideal.toml");
    let nominal = load("config/campaign-nominal.toml");
    assert!(!real.plant.is_ideal() && ideal.plant.is_ideal());
    assert_eq!(real.controller, ideal.controller);
    let mut s = ideal.sampler.clone();
    s.wind_m_s = real.sampler.wind_m_s;
    s.gust_m_s = real.sampler.gust_m_s;
    s.latency_s = real.sampler.latency_s;
    s.mismatch = real.sampler.mismatch;
    assert_eq!(s, real.sampler);
    assert_eq!(real.outcome, ideal.outcome);
    assert!(nominal.sampler.failures.is_empty() && nominal.sampler.nominal.is_some());
    assert_eq!(nominal.plant, real.plant);
    // The controller compensates the nominal 10 ms, whatever latency a run draws.
    assert_eq!(real.nominal_latency_s(), 0.01);
    for (set, key) in [
        ("sampler.mismatch.mass=1.5", "sampler.mismatch.mass"),
        (
            "plant.motor.rise_time_constant_s=0.0",
            "plant.motor.rise_time_constant_s",
        ),
        ("sampler.latency_s=[0.02,0.0]", "sampler.latency_s"),
        (
            "plant.esc.dropout_probability=1.0",
            "plant.esc.dropout_probability",
        ),
        ("sampler.motors=[5]", "sampler.motors"),
    ] {
        let e = Spec::load(Path::new("config/campaign.toml"), &[set.to_string()])
            .expect_err(set)
            .to_string();
        assert!(e.contains(key), "{set}: {e}");
    }
    let e = Spec::load(
        Path::new("config/campaign.toml"),
        &["plant.wind.speed=3".into()],
    )
    .expect_err("unknown key")
    .to_string();
    assert!(e.contains("speed"), "{e}");
}
