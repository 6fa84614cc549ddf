//! Worst-case files (`worst/*.toml`): one campaign run as a self-contained scenario, the resolved
//! spec and the drawn inputs inside, that `birotor sim --scenario` flies again bit-identically.
use super::run::{fly_traced, RunResult, TracePoint};
use super::sample::RunInputs;
use super::spec::Spec;
use crate::config::{ConfigError, KeyError, Validate};
use serde::{Deserialize, Serialize};
use std::path::Path;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReplayFile {
    pub campaign_run: ReplayRun,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReplayRun {
    /// The campaign seed the inputs were drawn with (for the record; the inputs are below).
    pub seed: u64,
    /// What the campaign measured, as JSON (the replay must reproduce it exactly).
    pub expected_json: String,
    pub inputs: RunInputs,
    pub spec: Spec,
}

impl Validate for ReplayFile {
    fn validate(&self) -> Result<(), KeyError> {
        self.campaign_run
            .spec
            .validate()
            .map_err(|e| e.within("campaign_run.spec"))
    }
}

impl ReplayFile {
    pub fn new(spec: &Spec, seed: u64, inputs: &RunInputs, result: &RunResult) -> Self {
        Self {
            campaign_run: ReplayRun {
                seed,
                expected_json: serde_json::to_string(result).unwrap_or_default(),
                inputs: *inputs,
                spec: spec.clone(),
            },
        }
    }

    pub fn load(path: &Path, sets: &[String]) -> Result<Self, ConfigError> {
        crate::config::load_with(path, sets)
    }

    /// Whether a scenario file is a campaign run (quietly: the load that follows says where
    /// the file came from).
    pub fn is_one(path: &Path) -> bool {
        let origin = crate::config::Origin::find(path);
        crate::config::load_origin(&origin, &[]).is_ok_and(|t| t.contains_key("campaign_run"))
    }

    pub fn to_toml(&self) -> anyhow::Result<String> {
        Ok(toml::to_string(self)?)
    }

    /// Fly it again: the result, whether it is the one recorded, and the flight.
    pub fn replay(&self) -> (RunResult, bool, Vec<TracePoint>) {
        let mut trace = Vec::new();
        let r = fly_traced(
            &self.campaign_run.spec,
            &self.campaign_run.inputs,
            Some(&mut trace),
        );
        let same = serde_json::to_string(&r).is_ok_and(|j| j == self.campaign_run.expected_json);
        (r, same, trace)
    }

    /// The flight as CSV: time, mode, true and estimated position, tilt, commands and speeds.
    pub fn csv(trace: &[TracePoint]) -> String {
        let mut out = String::from(
            "t,mode,x,y,z,vx,vy,vz,tilt_deg,r,x_est,y_est,z_est,c1,c2,c3,c4,w1,w2,w3,w4\n",
        );
        for p in trace {
            let (s, e) = (&p.truth, &p.estimate);
            out += &format!(
                "{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}\n",
                p.t_s,
                p.mode.name(),
                s.position.x,
                s.position.y,
                s.position.z,
                s.velocity.x,
                s.velocity.y,
                s.velocity.z,
                s.tilt().to_degrees(),
                s.body_rates.z,
                e.position.x,
                e.position.y,
                e.position.z,
                p.command[0],
                p.command[1],
                p.command[2],
                p.command[3],
                p.speeds[0],
                p.speeds[1],
                p.speeds[2],
                p.speeds[3]
            );
        }
        out
    }
}
