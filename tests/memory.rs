//! README "Speed": the daemon's resident memory while flying a real-time hover stays under
//! 20 MB. The real `birotor daemon` and `birotor sitl` as processes on ephemeral loopback ports;
//! VmRSS read from /proc after 2 s of flight (Linux only).
use std::process::{Child, Command, Stdio};
use std::time::Duration;

fn free_port() -> u16 {
    std::net::UdpSocket::bind("127.0.0.1:0")
        .and_then(|s| s.local_addr())
        .map(|a| a.port())
        .expect("a free port")
}

struct Killed(Child);
impl Drop for Killed {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn vm_kib(pid: u32, key: &str) -> Option<u64> {
    let s = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let line = s.lines().find(|l| l.starts_with(key))?;
    line.split_whitespace().nth(1)?.parse().ok()
}

#[test]
#[cfg(target_os = "linux")]
fn the_daemon_flies_in_under_20_mb() {
    let bin = env!("CARGO_BIN_EXE_birotor");
    let (port, gcs) = (free_port(), free_port());
    let gcs = format!("udpout:127.0.0.1:{gcs}");
    let spawn = |args: &[&str]| {
        Command::new(bin)
            .args(args)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("spawn birotor")
    };
    let d = Killed(spawn(&[
        "daemon",
        "--vehicle",
        &format!("udpin:127.0.0.1:{port}"),
        "--gcs",
        &gcs,
    ]));
    let _s = Killed(spawn(&[
        "sitl",
        "--link",
        &format!("udpout:127.0.0.1:{port}"),
        "--gcs",
        &gcs,
        "--duration-s",
        "4",
    ]));
    std::thread::sleep(Duration::from_millis(2000));
    let pid = d.0.id();
    let rss = vm_kib(pid, "VmRSS:").expect("VmRSS of the daemon");
    let peak = vm_kib(pid, "VmHWM:").unwrap_or(rss);
    println!("daemon VmRSS {rss} kB, VmHWM {peak} kB");
    assert!(rss > 0);
    assert!(
        peak < 20 * 1024,
        "daemon resident memory {rss} kB (peak {peak} kB), claim < 20 MB"
    );
}
