//! The autopilot inside `birotor sitl --autopilot`: a quadrotor that flies itself with its own
//! nominal controller (`flight::quad`), to set-points from a ground station or the scenario, and
//! hands its motors to a companion under the take-over contract (`flight::takeover`). Pure: the
//! SITL's shell steps it once per control period and speaks MAVLink for it.
use crate::config::{KeyError, Validate};
use crate::flight::quad::{QuadController, QuadGains, QuadTarget};
use crate::flight::state::State;
use crate::flight::takeover::{ClaimAnswer, Claimant, Takeover, TakeoverConfig, TakeoverEvent};
use crate::flight::vehicle::Vehicle;
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AutopilotConfig {
    /// The nominal controller (speed limit included).
    pub quad: QuadGains,
    pub takeover: TakeoverConfig,
    /// Set-points flown from the given vehicle time on (a scenario's leg); a ground station's
    /// SET_POSITION_TARGET_LOCAL_NED replaces the target at once.
    #[serde(default)]
    pub setpoints: Vec<Setpoint>,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Setpoint {
    pub t_s: f64,
    /// NED, m.
    pub position_m: [f64; 3],
}

impl Validate for AutopilotConfig {
    fn validate(&self) -> Result<(), KeyError> {
        self.quad.validate().map_err(|e| e.within("quad"))?;
        self.takeover.validate().map_err(|e| e.within("takeover"))?;
        for (i, s) in self.setpoints.iter().enumerate() {
            crate::config::duration(&format!("setpoints[{i}].t_s"), s.t_s)?;
            if !s.position_m.iter().all(|v| v.is_finite()) || s.position_m[2] > 0.0 {
                return Err(KeyError::new(
                    format!("setpoints[{i}].position_m"),
                    "must be finite and at or above the ground (z <= 0, NED)",
                ));
            }
        }
        Ok(())
    }
}

pub struct Autopilot {
    quad: QuadController,
    target: Option<QuadTarget>,
    setpoints: Vec<Setpoint>,
    next: usize,
    takeover: Takeover,
    armed: bool,
    /// On the ground after a flight (disarms once nobody holds the motors).
    landed: bool,
    /// The mixer's output this period (what the autopilot's own controller asks).
    mixer: [f64; 4],
}

impl Autopilot {
    pub fn new(cfg: &AutopilotConfig, vehicle: &Vehicle, period_s: f64) -> Self {
        let mut setpoints = cfg.setpoints.clone();
        setpoints.sort_by(|a, b| a.t_s.total_cmp(&b.t_s));
        Self {
            quad: QuadController::new(&cfg.quad, vehicle, period_s),
            target: None,
            setpoints,
            next: 0,
            takeover: Takeover::new(cfg.takeover),
            armed: true,
            landed: false,
            mixer: [0.0; 4],
        }
    }

    pub fn armed(&self) -> bool {
        self.armed
    }

    /// The vehicle touched down: the autopilot disarms (its land detector) unless a companion
    /// holds the motors; then it disarms when the claim ends.
    pub fn touchdown(&mut self) {
        self.landed = true;
        if self.takeover.claimant().is_none() {
            self.armed = false;
        }
    }

    pub fn disarm(&mut self) {
        self.armed = false;
    }

    pub fn set_target(&mut self, position: Vector3<f64>) {
        let yaw = self.target.map_or(0.0, |t| t.yaw);
        self.target = Some(QuadTarget { position, yaw });
    }

    pub fn target(&self) -> Option<Vector3<f64>> {
        self.target.map(|t| t.position)
    }

    pub fn takeover(&self) -> &Takeover {
        &self.takeover
    }

    pub fn claim(&mut self, now_us: u64, who: Claimant) -> ClaimAnswer {
        self.takeover.claim(now_us, who, self.armed)
    }

    pub fn release(&mut self, who: Claimant) -> bool {
        self.takeover.release(who)
    }

    pub fn command(&mut self, now_us: u64, who: Claimant, speeds: [f64; 4]) -> bool {
        self.takeover.command(now_us, who, speeds)
    }

    pub fn mixer(&self) -> &[f64; 4] {
        &self.mixer
    }

    /// One control period at vehicle time `now_us` on the autopilot's state estimate: the
    /// motors' command (the companion's while its override is fresh, else the mixer's).
    pub fn step(&mut self, now_us: u64, state: &State) -> ([f64; 4], Option<TakeoverEvent>) {
        while let Some(s) = self.setpoints.get(self.next) {
            if (s.t_s * 1e6) as u64 > now_us {
                break;
            }
            self.next += 1;
            self.set_target(Vector3::from(s.position_m));
        }
        let target = *self.target.get_or_insert(QuadTarget {
            position: state.position,
            yaw: state.euler().z,
        });
        if self.landed && self.takeover.claimant().is_none() {
            self.armed = false;
        }
        self.mixer = if self.armed {
            self.quad.step(state, &target).speeds
        } else {
            [0.0; 4]
        };
        self.takeover.output(now_us, self.armed, &self.mixer)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::flight::plant::Plant;
    use std::path::Path;

    fn root(f: &str) -> std::path::PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join(f)
    }

    #[test]
    fn it_flies_a_scenario_leg_and_a_claimed_override_replaces_its_mixer() {
        let v: Vehicle = crate::config::load(&root("config/pelican.toml")).expect("pelican");
        let quad: QuadGains = crate::config::load(&root("config/quad.toml")).expect("quad");
        let cfg = AutopilotConfig {
            quad,
            takeover: TakeoverConfig {
                command_timeout_s: 0.015,
                claim_timeout_s: 0.5,
            },
            setpoints: vec![Setpoint {
                t_s: 1.0,
                position_m: [5.0, 0.0, -4.0],
            }],
        };
        let mut ap = Autopilot::new(&cfg, &v, 0.01);
        let mut plant = Plant::new(
            v.clone(),
            State::at_rest(Vector3::new(0.0, 0.0, -4.0)),
            true,
        );
        let w = (v.weight_n() / (4.0 * v.thrust_coefficient_n_s2)).sqrt();
        plant.set_rotor_speeds([w; 4]);
        for k in 0..1000u64 {
            let (out, _) = ap.step(k * 10_000, plant.state());
            for _ in 0..10 {
                plant.step(&out, 1e-3);
            }
        }
        // 10 s: 5 m at ≤ 3 m/s is flown and settled (the controller's own test holds it so).
        let p = plant.state().position;
        assert!((p - Vector3::new(5.0, 0.0, -4.0)).norm() < 0.1, "{p}");
        let me = (1, 191);
        assert_eq!(ap.claim(10_000_000, me), ClaimAnswer::Accepted);
        assert!(ap.command(10_000_000, me, [1.0, 2.0, 3.0, 4.0]));
        assert_eq!(ap.step(10_000_000, plant.state()).0, [1.0, 2.0, 3.0, 4.0]);
        let (out, ev) = ap.step(10_020_000, plant.state());
        assert_eq!((out, ev), (*ap.mixer(), Some(TakeoverEvent::Stale)));
        ap.disarm();
        assert_eq!(ap.step(10_030_000, plant.state()).0, [0.0; 4]);
        assert_eq!(ap.claim(10_030_000, me), ClaimAnswer::DeniedDisarmed);
    }
}
