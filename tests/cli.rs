//! The built `birotor` on bad options and configuration values: each is refused with exit
//! status 2 (clap's for usage errors; ours for configuration), a message naming the key or option,
//! and no panic. The programs would otherwise open sockets and fly, so each case must fail fast:
//! a case that runs past the timeout is a failure too.
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

const TIMEOUT: Duration = Duration::from_secs(30);

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

/// Runs `birotor args…` from the repository root; returns (exit status, stderr).
fn run(args: &[&str]) -> (Option<i32>, String) {
    let out_dir = tempfile::tempdir().expect("tempdir");
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_birotor"));
    cmd.args(args)
        .current_dir(root())
        .env_remove("RUST_BACKTRACE")
        .env("RUST_LOG", "warn")
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped());
    if args.first() == Some(&"demo") {
        // Should a case not be refused, the demo must not write into the repository.
        cmd.arg("--out").arg(out_dir.path());
    }
    let mut child = cmd.spawn().expect("spawn birotor");
    let start = Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().expect("wait") {
            break s;
        }
        if start.elapsed() > TIMEOUT {
            let _ = child.kill();
            let _ = child.wait();
            panic!("birotor {args:?} still running after {TIMEOUT:?}: not refused");
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    let mut stderr = String::new();
    if let Some(mut e) = child.stderr.take() {
        use std::io::Read;
        let _ = e.read_to_string(&mut stderr);
    }
    (status.code(), stderr)
}

/// Refused: status 2, no panic, and `needle` (the key or option) in the message.
fn refused(args: &[&str], needle: &str) {
    let (code, stderr) = run(args);
    assert!(
        !stderr.contains("panicked") && !stderr.contains("stack backtrace"),
        "birotor {args:?} panicked:\n{stderr}"
    );
    assert_eq!(code, Some(2), "birotor {args:?}: status {code:?}\n{stderr}");
    assert!(
        stderr.contains(needle),
        "birotor {args:?}: message does not name {needle:?}:\n{stderr}"
    );
}

#[test]
fn daemon_rates() {
    refused(
        &["daemon", "--set", "rates.control_hz=4294967295"],
        "`rates.control_hz`",
    );
    refused(
        &["daemon", "--set", "rates.control_hz=0"],
        "`rates.control_hz`",
    );
    refused(
        &["daemon", "--set", "rates.heartbeat_hz=1e12"],
        "`rates.heartbeat_hz`",
    );
    refused(
        &["daemon", "--set", "rates.heartbeat_hz=1e-300"],
        "`rates.heartbeat_hz`",
    );
    refused(
        &["daemon", "--set", "rates.counters_hz=1e-20"],
        "`rates.counters_hz`",
    );
    refused(
        &["daemon", "--set", "rates.actuator_status_hz=nan"],
        "`rates.actuator_status_hz`",
    );
}

#[test]
fn daemon_supervisor_and_signing_values() {
    refused(
        &["daemon", "--set", "supervisor.delay_compensation_ms=1e300"],
        "`supervisor.delay_compensation_ms`",
    );
    refused(
        &["daemon", "--set", "supervisor.stale.report_after_s=nan"],
        "`supervisor.stale.report_after_s`",
    );
    refused(
        &["daemon", "--set", "supervisor.stale.descend_after_s=1e300"],
        "`supervisor.stale.descend_after_s`",
    );
    refused(
        &["daemon", "--set", "detector.telemetry_timeout_s=inf"],
        "`detector.telemetry_timeout_s`",
    );
    refused(
        &["daemon", "--set", "quad.max_speed_m_s=1e300"],
        "`quad.max_speed_m_s`",
    );
    refused(
        &[
            "daemon",
            "--set",
            "supervisor.landing.descent_speed_m_s=1e-9",
        ],
        "`supervisor.landing.descent_speed_m_s`",
    );
    refused(
        &["daemon", "--set", "signing.max_streams=0"],
        "`signing.max_streams`",
    );
    refused(
        &[
            "daemon",
            "--set",
            "signing.allow_unsigned_links=[\"radio\"]",
        ],
        "signing.allow_unsigned_links",
    );
    refused(
        &["daemon", "--set", "link.vehicle=nonsense"],
        "link.vehicle",
    );
}

#[test]
fn sitl_options_and_values() {
    refused(&["sitl", "--speed", "1e-300"], "'--speed");
    refused(&["sitl", "--speed", "1e300"], "'--speed");
    refused(&["sitl", "--speed", "nan"], "'--speed");
    refused(&["sitl", "--delay-ms", "1e300"], "'--delay-ms");
    refused(&["sitl", "--delay-ms=-1"], "'--delay-ms");
    refused(&["sitl", "--duration-s=nan"], "'--duration-s");
    refused(&["sitl", "--duration-s=1e300"], "'--duration-s");
    refused(
        &["sitl", "--set", "telemetry.gcs_state_hz=1e9"],
        "`telemetry.gcs_state_hz`",
    );
    refused(
        &["sitl", "--set", "telemetry.esc_info_hz=0"],
        "`telemetry.esc_info_hz`",
    );
    // 3 Hz does not divide the 1000 Hz plant.
    refused(
        &["sitl", "--set", "rates.control_hz=3"],
        "`rates.control_hz`",
    );
    refused(
        &[
            "sitl",
            "--set",
            "failures=[{t_s=1e300, motor=2, kind=\"off\"}]",
        ],
        "`failures[0].t_s`",
    );
}

#[test]
fn demo_options() {
    refused(&["demo", "--delay-ms=1e300"], "'--delay-ms");
    refused(&["demo", "--delay-ms=-5"], "'--delay-ms");
    refused(&["demo", "--hover-s=inf"], "'--hover-s");
    refused(&["demo", "--motor", "7"], "'--motor");
}

#[test]
fn sim_and_study_values() {
    refused(&["sim", "--set", "duration_s=1e300"], "`duration_s`");
    refused(
        &["sim", "--set", "rates.plant_hz=4294967295"],
        "`rates.plant_hz`",
    );
    refused(
        &["sim", "--set", "rates.control_hz=0"],
        "`rates.control_hz`",
    );
    refused(&["stability", "--spins", "0"], "'--spins");
    refused(&["stability", "--spins", "3,nan"], "'--spins");
    refused(
        &["envelope", "--set", "envelope.settle_within_s=1e300"],
        "`envelope.settle_within_s`",
    );
    refused(
        &["envelope", "--set", "envelope.speeds_m_s=[1e300]"],
        "`envelope.speeds_m_s`",
    );
}

fn fifo(dir: &Path) -> PathBuf {
    let p = dir.join("fifo");
    let ok = Command::new("mkfifo")
        .arg(&p)
        .status()
        .expect("mkfifo")
        .success();
    assert!(ok, "mkfifo failed");
    p
}

#[test]
fn config_files_must_be_small_regular_files() {
    let dir = tempfile::tempdir().expect("tempdir");
    let big = dir.path().join("big.toml");
    std::fs::write(&big, format!("# {}\n", "x".repeat(2 << 20))).expect("write");
    let fifo = fifo(dir.path());
    let d = dir.path().to_str().expect("utf-8 path");
    let (b, f) = (
        big.to_str().expect("utf-8 path"),
        fifo.to_str().expect("utf-8 path"),
    );
    for (flag, program) in [
        ("--config", "daemon"),
        ("--scenario", "sitl"),
        ("--scenario", "sim"),
    ] {
        refused(&[program, flag, "/dev/urandom"], "not a regular file");
        refused(&[program, flag, d], "not a regular file");
        refused(&[program, flag, f], "not a regular file");
        refused(&[program, flag, b], "byte limit");
    }
    // Included files obey the same rules.
    refused(
        &["daemon", "--set", "laws.file=\"/dev/urandom\""],
        "/dev/urandom: not a regular file",
    );
}

#[test]
fn signing_key_files() {
    let dir = tempfile::tempdir().expect("tempdir");
    let short = dir.path().join("short.key");
    std::fs::write(&short, "abcd\n").expect("write");
    let bad = dir.path().join("bad.key");
    std::fs::write(&bad, format!("{}zz\n", "0".repeat(62))).expect("write");
    let fifo = fifo(dir.path());
    for program in ["daemon", "sitl", "demo"] {
        let s = short.to_str().expect("utf-8 path");
        refused(&[program, "--signing-key", s], "64 hex digits");
        let b = bad.to_str().expect("utf-8 path");
        refused(
            &[program, "--signing-key", b],
            "character 63 is not a hex digit",
        );
        refused(
            &[program, "--signing-key", "/dev/urandom"],
            "not a regular file",
        );
        let f = fifo.to_str().expect("utf-8 path");
        refused(&[program, "--signing-key", f], "not a regular file");
        refused(
            &[program, "--signing-key", "/nonexistent/key"],
            "/nonexistent/key",
        );
    }
}

#[test]
fn parameter_files() {
    let dir = tempfile::tempdir().expect("tempdir");
    let write = |name: &str, text: &str| {
        let p = dir.path().join(name);
        std::fs::write(&p, text).expect("write");
        p.to_str().expect("utf-8 path").to_string()
    };
    let range = write("range.params", "BS_K_UPSILON = 1e9\n");
    refused(&["daemon", "--params", &range], "BS_K_UPSILON out of range");
    let unknown = write("unknown.params", "NO_SUCH = 1\n");
    refused(
        &["daemon", "--params", &unknown],
        "unknown parameter `NO_SUCH`",
    );
    let text = write("text.params", "BR_LAW = \"pid\"\n");
    refused(&["daemon", "--params", &text], "must be a number");
    let integer = write("integer.params", "DET_FLAG_MASK = 2.5\n");
    refused(&["daemon", "--params", &integer], "must be an integer");
    // In range alone, but against the configuration's own rule (the ladder's rungs in order).
    let rungs = write("rungs.params", "STALE_REPORT = 5.0\n");
    refused(&["daemon", "--params", &rungs], "rungs.params");
    refused(
        &["daemon", "--params", "/dev/urandom"],
        "not a regular file",
    );
    let f = fifo(dir.path());
    refused(
        &["daemon", "--params", f.to_str().expect("utf-8")],
        "not a regular file",
    );
}

/// `birotor demo | head`: the reader has gone before the demo prints (its read end is closed at
/// once); the demo still ends normally, without a panic on the closed pipe (it panicked with
/// exit status 101 before `app::say!`).
#[test]
fn a_closed_stdout_is_not_a_crash() {
    let out_dir = tempfile::tempdir().expect("tempdir");
    let mut child = Command::new(env!("CARGO_BIN_EXE_birotor"))
        .args(["demo", "--out"])
        .arg(out_dir.path())
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn");
    drop(child.stdout.take()); // the pipe's only read end
    let status = child.wait().expect("wait");
    let mut stderr = String::new();
    if let Some(mut e) = child.stderr.take() {
        use std::io::Read;
        let _ = e.read_to_string(&mut stderr);
    }
    assert!(!stderr.contains("panicked"), "{stderr}");
    assert_eq!(status.code(), Some(0), "{stderr}");
    assert!(
        out_dir.path().join("summary.json").is_file(),
        "the demo did not finish"
    );
}
