//! The two birotor laws behind one type, their kind and their gains file. What they share is in
//! `attitude` (the inner loop) and `reference` (what they track).
use super::attitude::{AttitudeLoop, LawOutput, TiltLimits};
use super::backstepping::{BacksteppingGains, BacksteppingLaw};
use super::pid::{PidGains, PidLaw};
use super::reference::Reference;
use super::rotors::Pair;
use super::state::State;
use super::vehicle::Vehicle;
use crate::config::{KeyError, Validate};
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LawKind {
    Pid,
    Backstepping,
}

impl LawKind {
    pub fn name(self) -> &'static str {
        match self {
            LawKind::Pid => "pid",
            LawKind::Backstepping => "backstepping",
        }
    }
}

impl std::str::FromStr for LawKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "pid" => Ok(LawKind::Pid),
            "backstepping" => Ok(LawKind::Backstepping),
            _ => Err(format!("unknown law `{s}` (pid or backstepping)")),
        }
    }
}

/// A laws file: the gains of both laws.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LawsConfig {
    pub limits: TiltLimits,
    pub pid: PidGains,
    pub backstepping: BacksteppingGains,
}

impl Validate for LawsConfig {
    fn validate(&self) -> Result<(), KeyError> {
        self.limits.validate().map_err(|e| e.within("limits"))?;
        self.pid.validate().map_err(|e| e.within("pid"))?;
        self.backstepping
            .validate()
            .map_err(|e| e.within("backstepping"))
    }
}

/// A birotor law with its state: one `step` per control period.
#[derive(Debug, Clone)]
pub enum Law {
    Pid(PidLaw),
    Backstepping(BacksteppingLaw),
}

impl Law {
    pub fn new(
        kind: LawKind,
        laws: &LawsConfig,
        vehicle: &Vehicle,
        pair: Pair,
        period_s: f64,
    ) -> Self {
        match kind {
            LawKind::Pid => Law::Pid(PidLaw::new(
                &laws.pid,
                &laws.limits,
                vehicle,
                pair,
                period_s,
            )),
            LawKind::Backstepping => Law::Backstepping(BacksteppingLaw::new(
                &laws.backstepping,
                &laws.limits,
                vehicle,
                pair,
                period_s,
            )),
        }
    }

    pub fn kind(&self) -> LawKind {
        match self {
            Law::Pid(_) => LawKind::Pid,
            Law::Backstepping(_) => LawKind::Backstepping,
        }
    }

    pub fn attitude_loop(&mut self) -> &mut AttitudeLoop {
        match self {
            Law::Pid(l) => &mut l.inner,
            Law::Backstepping(l) => &mut l.inner,
        }
    }

    pub fn step(&mut self, state: &State, reference: &Reference) -> LawOutput {
        match self {
            Law::Pid(l) => l.step(state, reference),
            Law::Backstepping(l) => l.step(state, reference),
        }
    }
}
