//! README "Handover envelope", "With the recovery": issue 9's realistic hand-over states flown
//! through the daemon's supervisor recover and land, but for the 30° tilts combined with a
//! 3 rad/s tumble that adds to them.
use birotor::app::daemon_config::DaemonConfig;
use birotor::sim::recovery_envelope::sweep;
use birotor::sim::scenario::Scenario;
use std::path::Path;

#[test]
fn the_readme_recovery_envelope_holds() {
    let s = Scenario::load_with(Path::new("config/envelope.toml"), &[]).expect("envelope.toml");
    let g = s.envelope.as_ref().expect("envelope");
    let grid = g.recovery.clone().expect("envelope.recovery");
    let cfg = DaemonConfig::load(Path::new("config/daemon.toml"), &[]).expect("daemon.toml");
    let make = || cfg.supervisor();
    let cases = sweep(
        &grid,
        &cfg.vehicle,
        &g.failed_motors,
        &[("primary axis", &make)],
        cfg.period_s(),
    );
    for m in &g.failed_motors {
        let mine: Vec<_> = cases.iter().filter(|c| c.failed_motor == *m).collect();
        let passed = mine.iter().filter(|c| c.passed).count();
        assert_eq!((passed, mine.len()), (354, 375), "motor {m}");
        // Every failure is a 30° tilt with a 3 rad/s rate.
        assert!(mine
            .iter()
            .filter(|c| !c.passed)
            .all(|c| c.tilt_deg == 30.0 && c.rate_rad_s == 3.0));
        // Every level start without a rate lands, at any speed.
        assert!(mine
            .iter()
            .filter(|c| c.tilt_deg == 0.0 && c.rate_rad_s == 0.0)
            .all(|c| c.passed));
    }
}
