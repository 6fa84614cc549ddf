//! The binary works from any folder: the shipped configuration is compiled in, a file on disk at a
//! default path wins, and `birotor config show` prints what the programs load.
use birotor::app::daemon_config::DaemonConfig;
use birotor::config::{self, embedded, Origin};
use std::path::Path;
use std::process::{Command, Output};

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

/// `birotor args…` run in `dir`, logging at info.
fn birotor(dir: &Path, args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_birotor"))
        .args(args)
        .current_dir(dir)
        .env("RUST_LOG", "info")
        .output()
        .expect("run birotor")
}

fn stdout(o: &Output) -> String {
    String::from_utf8(o.stdout.clone()).expect("utf-8 stdout")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn sorted_names(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
        .collect();
    v.sort();
    v
}

fn summary(dir: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(dir.join("summary.json")).expect("summary.json");
    serde_json::from_str(&text).expect("summary.json is JSON")
}

#[test]
fn every_file_in_config_is_built_in() {
    let on_disk = sorted_names(&root().join("config"));
    let built_in: Vec<String> = embedded::FILES.iter().map(|f| f.name.into()).collect();
    assert_eq!(
        on_disk, built_in,
        "config/ and config::embedded::FILES differ"
    );
    for f in embedded::FILES {
        let disk = std::fs::read_to_string(root().join("config").join(f.name)).expect("read");
        assert_eq!(
            disk, f.text,
            "{}: built-in text differs from the file",
            f.name
        );
        assert!(f.text.len() as u64 <= config::MAX_FILE_BYTES, "{}", f.name);
    }
}

#[test]
fn built_in_files_and_their_includes_resolve_as_on_disk() {
    // Every shipped file, read from the binary with its includes looked up among the built-in
    // files, is the same merged table as the file read from the checkout.
    for f in embedded::FILES {
        let built_in = config::load_origin(&Origin::Embedded(f.name), &[])
            .unwrap_or_else(|e| panic!("built-in {}: {e}", f.name));
        let disk = config::load_table(&root().join("config").join(f.name)).expect("disk");
        assert_eq!(built_in, disk, "{}", f.name);
    }
    // Two levels of includes (daemon-case-study → daemon → pelican, laws, quad, detector), typed.
    let t = config::load_origin(&Origin::Embedded("daemon-case-study.toml"), &[]).unwrap();
    let path = Path::new("config/daemon-case-study.toml");
    let built_in: DaemonConfig = config::parse(t, path).unwrap();
    assert_eq!(
        built_in,
        DaemonConfig::load(&root().join(path), &[]).unwrap()
    );
    // A relative include in a built-in file names a built-in file; another is refused, named.
    let e = config::load_origin(
        &Origin::Embedded("daemon.toml"),
        &["vehicle.file=\"nope.toml\"".into()],
    )
    .unwrap_err()
    .to_string();
    assert!(
        e.contains("config/nope.toml") && e.contains("not a built-in"),
        "{e}"
    );
}

#[test]
fn only_a_missing_default_path_falls_back() {
    let dir = tempfile::tempdir().unwrap();
    // Not a default path: stays on disk, and fails naming it.
    let elsewhere = dir.path().join("config/daemon.toml");
    assert_eq!(Origin::find(&elsewhere), Origin::Disk(elsewhere.clone()));
    assert!(DaemonConfig::load(&elsewhere, &[]).is_err());
    // In the checkout (the tests' working folder) the files are on disk.
    for p in [
        "config/daemon.toml",
        "config/nope.toml",
        "daemon.toml",
        "other/daemon.toml",
    ] {
        assert_eq!(Origin::find(Path::new(p)), Origin::Disk(p.into()), "{p}");
    }
}

#[test]
fn demo_from_an_empty_folder_lands_and_writes_its_outputs_there() {
    let dir = tempfile::tempdir().unwrap();
    let o = birotor(dir.path(), &["demo"]);
    let log = stderr(&o);
    assert!(o.status.success(), "{}\n{log}", o.status);
    for default in ["config/daemon.toml", "config/sitl-hover.toml"] {
        assert!(
            log.contains(&format!("{default} is not on disk: using the built-in")),
            "{default}: {log}"
        );
    }
    // Only its outputs, in the folder it ran in.
    assert_eq!(sorted_names(dir.path()), ["out"]);
    let out = dir.path().join("out/demo");
    assert_eq!(
        sorted_names(&out),
        [
            "daemon.tlog",
            "errors.png",
            "motors.png",
            "path3d.png",
            "sitl.tlog",
            "summary.json"
        ]
    );
    for f in sorted_names(&out) {
        assert!(
            std::fs::metadata(out.join(&f)).unwrap().len() > 0,
            "{f} empty"
        );
    }
    let anywhere = summary(&out);
    assert_eq!(anywhere["final_mode"], "LANDED", "{anywhere}");
    // The built-in defaults are the checkout's files: in lockstep the flight is a function of the
    // configuration, so it is the same flight to the last bit (the wall-clock time and the
    // settling time after landing aside).
    let there = tempfile::tempdir().unwrap();
    let o = birotor(root(), &["demo", "--out", there.path().to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let checkout = summary(there.path());
    for k in [
        "law",
        "failed_motor",
        "failure",
        "final_mode",
        "detection_latency_ms",
        "altitude_loss_m",
        "landing_error_m",
        "touchdown_speed_m_s",
        "max_tilt_deg",
    ] {
        assert_eq!(anywhere[k], checkout[k], "{k}");
    }
}

#[test]
fn config_show_parses_back_to_what_the_programs_load() {
    let empty = tempfile::tempdir().unwrap();
    let sets = ["supervisor.law=\"pid\"", "rates.heartbeat_hz=2"];
    let path = Path::new("config/daemon.toml");
    for dir in [root(), empty.path()] {
        for with_sets in [false, true] {
            let sets: &[&str] = if with_sets { &sets } else { &[] };
            let mut args = vec!["config", "show"];
            for s in sets {
                args.extend(["--set", s]);
            }
            let o = birotor(dir, &args);
            assert!(o.status.success(), "{}", stderr(&o));
            let table: toml::Table = stdout(&o).parse().expect("config show prints TOML");
            assert!(!table.contains_key("file"), "includes resolved");
            let shown: DaemonConfig = config::parse(table, path).expect("parses as the daemon's");
            let owned: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
            let loaded = DaemonConfig::load(&root().join(path), &owned).unwrap();
            assert_eq!(shown, loaded, "{} {sets:?}", dir.display());
        }
    }
    // A bad value is refused as the programs refuse it, naming the key.
    let o = birotor(
        empty.path(),
        &["config", "show", "--set", "rates.heartbeat_hz=0"],
    );
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("rates.heartbeat_hz"), "{}", stderr(&o));
}

#[test]
fn a_file_on_disk_wins_and_includes_beside_it() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::create_dir(dir.path().join("config")).unwrap();
    // A user's configuration started from `config show`, changed, saved at the default path.
    let o = birotor(
        dir.path(),
        &["config", "show", "--set", "supervisor.law=\"pid\""],
    );
    assert!(o.status.success(), "{}", stderr(&o));
    // ...and without the primary-axis landing, so that the PID flies it after the recovery.
    let mut t: toml::Table = stdout(&o).parse().unwrap();
    t["supervisor"]["recovery"]
        .as_table_mut()
        .unwrap()
        .remove("landing");
    std::fs::write(
        dir.path().join("config/daemon.toml"),
        toml::to_string(&t).unwrap(),
    )
    .unwrap();
    let o = birotor(dir.path(), &["config", "show"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let t: toml::Table = stdout(&o).parse().unwrap();
    let cfg: DaemonConfig = config::parse(t, Path::new("config/daemon.toml")).unwrap();
    assert_eq!(cfg.supervisor.law.name(), "pid");
    assert!(stdout(&o).starts_with("# birotor config show daemon.toml: config/daemon.toml,"));
    let list = stdout(&birotor(dir.path(), &["config", "list"]));
    let overridden: Vec<&str> = list.lines().filter(|l| l.contains("overrides")).collect();
    assert_eq!(overridden.len(), 1, "{list}");
    assert!(
        overridden[0].starts_with("daemon.toml ")
            && overridden[0].ends_with(" daemon    (config/daemon.toml on disk overrides it)"),
        "{list}"
    );
    // The demo flies it.
    let o = birotor(dir.path(), &["demo"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(summary(&dir.path().join("out/demo"))["law"], "pid");
    // A disk file's relative include is looked up beside it, never among the built-in files.
    let hover = embedded::get("hover.toml").unwrap().text;
    std::fs::write(dir.path().join("config/hover.toml"), hover).unwrap();
    let o = birotor(dir.path(), &["config", "show", "hover"]);
    assert_eq!(o.status.code(), Some(2));
    let e = stderr(&o);
    assert!(
        ["config/pelican.toml", "config/laws.toml"]
            .iter()
            .any(|inc| e.contains(&format!("{inc}: No such file"))),
        "{e}"
    );
}

#[test]
fn plot_draws_the_demos_tlogs_and_prints_what_happened() {
    let dir = tempfile::tempdir().unwrap();
    let o = birotor(dir.path(), &["demo", "--out", "d"]);
    assert!(o.status.success(), "{}", stderr(&o));
    for tlog in ["daemon", "sitl"] {
        let path = format!("d/{tlog}.tlog");
        let out = format!("p-{tlog}");
        let o = birotor(dir.path(), &["plot", &path, "--out", &out]);
        assert!(o.status.success(), "{}", stderr(&o));
        for f in ["errors.png", "path3d.png", "motors.png"] {
            let len = std::fs::metadata(dir.path().join(&out).join(f)).map_or(0, |m| m.len());
            assert!(len > 10_000, "{tlog}: {f} is {len} bytes");
        }
        let text = stdout(&o);
        // The demo's flight: 5 s of hover, the failure, about 13 s of birotor landing and the
        // settling after touchdown, a state every 10 ms of vehicle time.
        let states: usize = text
            .lines()
            .last()
            .and_then(|l| l.split(", ").nth(1))
            .and_then(|l| l.split(' ').next())
            .and_then(|n| n.parse().ok())
            .unwrap_or_else(|| panic!("no state count in {text}"));
        assert!((1500..=6000).contains(&states), "{tlog}: {states} states");
        if tlog == "daemon" {
            // Its status texts, in vehicle time: the failure just after 5 s, then the landing.
            let at = |what: &str| {
                text.lines()
                    .find(|l| l.contains(what))
                    .and_then(|l| l.split(" s ").next())
                    .and_then(|t| t.trim().parse::<f64>().ok())
                    .unwrap_or_else(|| panic!("no `{what}` in {text}"))
            };
            let failed = at("motor 2 failed");
            assert!((5.0..5.1).contains(&failed), "failure seen at {failed} s");
            assert!(at("mode LANDED") > failed + 5.0);
        }
    }
    // Not a tlog: refused, naming the file.
    std::fs::write(dir.path().join("bad.tlog"), b"not a tlog").unwrap();
    let o = birotor(dir.path(), &["plot", "bad.tlog"]);
    assert!(
        !o.status.success() && stderr(&o).contains("bad.tlog"),
        "{}",
        stderr(&o)
    );
}
