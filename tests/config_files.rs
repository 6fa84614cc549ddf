//! Configuration files: every shipped file loads, mistakes are rejected with the key named.
use birotor::config;
use birotor::flight::vehicle::Vehicle;
use birotor::sim::scenario::Scenario;
use std::path::Path;

#[test]
fn every_shipped_scenario_loads() {
    for f in [
        "config/case-study.toml",
        "config/case-study-printed-fo.toml",
        "config/case-study-roll.toml",
        "config/case-study-628.toml",
        "config/hover.toml",
        "config/envelope.toml",
    ] {
        Scenario::load(Path::new(f)).unwrap_or_else(|e| panic!("{f}: {e}"));
    }
}

#[test]
fn variants_differ_only_where_they_say() {
    let base = Scenario::load(Path::new("config/case-study.toml")).unwrap();
    let fo = Scenario::load(Path::new("config/case-study-printed-fo.toml")).unwrap();
    assert_eq!(fo.vehicle.rotational_drag_n_m_s, [1.0, 1.0, 2.0]);
    let mut same = fo.clone();
    same.vehicle.rotational_drag_n_m_s = base.vehicle.rotational_drag_n_m_s;
    same.name = base.name.clone();
    same.description = base.description.clone();
    assert_eq!(same, base);
    // An included file's own include is overridden by the including file's.
    let s628 = Scenario::load(Path::new("config/case-study-628.toml")).unwrap();
    let defaults = Scenario::load(Path::new("config/hover.toml")).unwrap();
    assert_eq!(s628.laws, defaults.laws);
    assert_ne!(s628.laws, base.laws);
    assert_eq!(s628.vehicle.max_rotor_speed_rad_s, 628.0);
    let roll = Scenario::load(Path::new("config/case-study-roll.toml")).unwrap();
    assert_eq!(roll.failed_motor, 1);
    assert_eq!(roll.initial.body_rates_rad_s, [0.0, 0.0, -3.0]);
}

fn rejected(sets: &[&str]) -> String {
    let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
    match Scenario::load_with(Path::new("config/case-study.toml"), &sets) {
        Ok(_) => panic!("{sets:?} was accepted"),
        Err(e) => e.to_string(),
    }
}

#[test]
fn impossible_values_are_rejected_with_the_key() {
    assert!(rejected(&["vehicle.mass_kg=-1.25"]).contains("vehicle.mass_kg"));
    assert!(
        rejected(&["vehicle.max_rotor_speed_rad_s=0"]).contains("vehicle.max_rotor_speed_rad_s")
    );
    assert!(rejected(&["rates.control_hz=300"]).contains("rates.control_hz"));
    assert!(rejected(&["failed_motor=5"]).contains("failed_motor"));
    assert!(rejected(&["vehicle.inertia_kg_m2=[0.01,0.01,0.5]"]).contains("vehicle.inertia_kg_m2"));
    assert!(rejected(&["laws.pid.filter.zeta=0"]).contains("laws.pid.filter.zeta"));
    assert!(rejected(&["duration_s=nan"]).contains("duration_s"));
}

#[test]
fn unknown_keys_are_rejected_with_the_key() {
    assert!(rejected(&["vehicle.mass=1.25"]).contains("mass"));
    assert!(rejected(&["laws.pid.kp=3"]).contains("kp"));
    assert!(rejected(&["colour=\"red\""]).contains("colour"));
}

#[test]
fn a_missing_file_names_the_path() {
    let e = config::load::<Vehicle>(Path::new("config/nope.toml")).unwrap_err();
    assert!(e.to_string().contains("config/nope.toml"));
}
