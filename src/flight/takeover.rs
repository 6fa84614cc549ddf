//! The motor take-over contract between an autopilot and the companion (the daemon in the
//! monitor role), pure and shared by both sides: the SITL's `--autopilot` holds a [`Takeover`],
//! the daemon a [`Claimer`], and the ArduPilot bridge (`autopilot/ardupilot/birotor_bridge.lua`)
//! implements the same rules in Lua.
//!
//! 1. **Claim.** The companion asks for the motors (on MAVLink: COMMAND_LONG
//!    `MAV_CMD_USER_1`, param1 = 1); the autopilot answers (COMMAND_ACK) ACCEPTED, or DENIED when
//!    it is disarmed or another companion holds the claim. A claim already held by the same
//!    companion is accepted again (a lost ACK is retried).
//! 2. **Commands.** While claimed, each rotor command of the claimant (HIL_ACTUATOR_CONTROLS)
//!    drives the motors for `command_timeout_s` from its arrival (about 1.5 control periods, as
//!    ArduPilot's `set_output_pwm_chan_timeout` in `applets/motor_failure_test.lua`); a stale
//!    command returns the motors to the autopilot's own mixer until the next one. Commands from
//!    anyone else, or without a claim, are ignored and counted.
//! 3. **Lapse.** No command from the claimant for `claim_timeout_s`, a release (param1 = 0) or a
//!    disarm ends the claim (announced); the companion must claim again.
use crate::config::{positive, KeyError, Validate};
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TakeoverConfig {
    /// Each command drives the motors this long from its arrival.
    pub command_timeout_s: f64,
    /// No command for this long ends the claim.
    pub claim_timeout_s: f64,
}

impl Validate for TakeoverConfig {
    fn validate(&self) -> Result<(), KeyError> {
        positive("command_timeout_s", self.command_timeout_s)?;
        positive("claim_timeout_s", self.claim_timeout_s)?;
        if self.claim_timeout_s < self.command_timeout_s {
            return Err(KeyError::new(
                "claim_timeout_s",
                "must be at least command_timeout_s",
            ));
        }
        Ok(())
    }
}

/// A companion's MAVLink address (system, component).
pub type Claimant = (u8, u8);

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ClaimAnswer {
    Accepted,
    /// Not armed: nothing to take over.
    DeniedDisarmed,
    /// Another companion holds the motors.
    DeniedTaken,
}

/// Who drives the motors this period.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Source {
    Mixer,
    Companion,
}

/// What changed this period, for the shell to announce.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TakeoverEvent {
    /// The claimant's command went stale: the mixer flies.
    Stale,
    /// A fresh command after a stale spell.
    Fresh,
    /// The claim ended (no command for `claim_timeout_s`, or disarmed).
    Lapsed,
}

/// The autopilot's side.
#[derive(Debug, Clone)]
pub struct Takeover {
    cfg: TakeoverConfig,
    claimant: Option<Claimant>,
    /// Vehicle time (µs) of the claim, and the latest command with its arrival.
    claimed_us: u64,
    command: Option<(u64, [f64; 4])>,
    source: Source,
    /// Commands ignored: not the claimant, or no claim.
    pub ignored: u64,
    /// Periods flown by the mixer while claimed (stale commands).
    pub stale_periods: u64,
}

impl Takeover {
    pub fn new(cfg: TakeoverConfig) -> Self {
        Self {
            cfg,
            claimant: None,
            claimed_us: 0,
            command: None,
            source: Source::Mixer,
            ignored: 0,
            stale_periods: 0,
        }
    }

    pub fn claimant(&self) -> Option<Claimant> {
        self.claimant
    }

    pub fn config(&self) -> &TakeoverConfig {
        &self.cfg
    }

    pub fn claim(&mut self, now_us: u64, who: Claimant, armed: bool) -> ClaimAnswer {
        if !armed {
            return ClaimAnswer::DeniedDisarmed;
        }
        match self.claimant {
            Some(c) if c != who => ClaimAnswer::DeniedTaken,
            Some(_) => ClaimAnswer::Accepted,
            None => {
                self.claimant = Some(who);
                self.claimed_us = now_us;
                self.command = None;
                ClaimAnswer::Accepted
            }
        }
    }

    /// A release by the claimant (others are ignored). Whether it ended a claim.
    pub fn release(&mut self, who: Claimant) -> bool {
        if self.claimant == Some(who) {
            self.claimant = None;
            self.command = None;
            self.source = Source::Mixer;
            return true;
        }
        false
    }

    /// A rotor command (rad/s) from `who`, arriving at `now_us`. Whether it was taken.
    pub fn command(&mut self, now_us: u64, who: Claimant, speeds: [f64; 4]) -> bool {
        if self.claimant != Some(who) {
            self.ignored += 1;
            return false;
        }
        self.command = Some((now_us, speeds));
        true
    }

    /// The motors' command at `now_us`: the claimant's while fresh, else the mixer's.
    pub fn output(
        &mut self,
        now_us: u64,
        armed: bool,
        mixer: &[f64; 4],
    ) -> ([f64; 4], Option<TakeoverEvent>) {
        let Some(_) = self.claimant else {
            return (*mixer, None);
        };
        let last = self.command.map_or(self.claimed_us, |(t, _)| t);
        let age_s = now_us.saturating_sub(last) as f64 * 1e-6;
        if !armed || age_s >= self.cfg.claim_timeout_s {
            self.claimant = None;
            self.command = None;
            self.source = Source::Mixer;
            return (*mixer, Some(TakeoverEvent::Lapsed));
        }
        let fresh = self.command.filter(|(t, _)| {
            (now_us.saturating_sub(*t) as f64 * 1e-6) < self.cfg.command_timeout_s
        });
        let (out, source) = match fresh {
            Some((_, s)) => (s, Source::Companion),
            None => (*mixer, Source::Mixer),
        };
        let ev = match (self.source, source) {
            (Source::Companion, Source::Mixer) => Some(TakeoverEvent::Stale),
            (Source::Mixer, Source::Companion) if self.stale_periods > 0 => {
                Some(TakeoverEvent::Fresh)
            }
            _ => None,
        };
        if source == Source::Mixer && self.command.is_some() {
            self.stale_periods += 1;
        }
        self.source = source;
        (out, ev)
    }

    pub fn source(&self) -> Source {
        self.source
    }
}

/// The companion's side: when to (re)claim, from what it hears back and what the autopilot's
/// outputs show.
#[derive(Debug, Clone)]
pub struct Claimer {
    cfg: ClaimerConfig,
    state: ClaimState,
    /// Core time (µs) the last claim was sent.
    sent_us: Option<u64>,
    /// Consecutive output reports that did not match the commands sent.
    mismatched: u32,
    pub claims_sent: u64,
    pub refused: u64,
    pub stale: u64,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ClaimerConfig {
    /// Re-send the claim when unanswered or refused for this long.
    pub retry_s: f64,
    /// This many consecutive output reports unlike our commands: the override is not in effect
    /// (stale or lapsed); claim again.
    pub mismatch_reports: u32,
    /// An output matches our command within this fraction of ω_max (PWM is quantised to 1 µs
    /// of about 1000).
    pub match_tolerance: f64,
}

impl Validate for ClaimerConfig {
    fn validate(&self) -> Result<(), KeyError> {
        positive("retry_s", self.retry_s)?;
        positive("match_tolerance", self.match_tolerance)?;
        if self.mismatch_reports == 0 {
            return Err(KeyError::new("mismatch_reports", "must be at least 1"));
        }
        Ok(())
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ClaimState {
    /// No failure yet: nothing claimed, nothing sent.
    Idle,
    /// Claim sent, no answer yet (or refused: retried).
    Claiming,
    Held,
}

/// What the companion should do or say now.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ClaimAction {
    SendClaim,
    /// The claim was acknowledged.
    Held,
    /// Refused (DENIED or another refusal): said once per refusal, retried after `retry_s`.
    Refused,
    /// The outputs do not show our commands: the override went stale or lapsed; claiming again.
    NotInEffect,
}

impl Claimer {
    pub fn new(cfg: ClaimerConfig) -> Self {
        Self {
            cfg,
            state: ClaimState::Idle,
            sent_us: None,
            mismatched: 0,
            claims_sent: 0,
            refused: 0,
            stale: 0,
        }
    }

    pub fn state(&self) -> ClaimState {
        self.state
    }

    /// One control step at core time `now_us` from the failure on: whether to send the claim.
    pub fn step(&mut self, now_us: u64) -> Option<ClaimAction> {
        if self.state == ClaimState::Idle {
            self.state = ClaimState::Claiming;
        }
        if self.state != ClaimState::Claiming {
            return None;
        }
        let retry_us = (self.cfg.retry_s * 1e6).round() as u64;
        let due = self
            .sent_us
            .is_none_or(|t| now_us.saturating_sub(t) >= retry_us);
        if due {
            self.sent_us = Some(now_us);
            self.claims_sent += 1;
            return Some(ClaimAction::SendClaim);
        }
        None
    }

    /// The autopilot's answer to our claim.
    pub fn answer(&mut self, accepted: bool) -> Option<ClaimAction> {
        if self.state == ClaimState::Idle {
            return None; // an answer to nothing we asked
        }
        if accepted {
            let was = self.state;
            self.state = ClaimState::Held;
            self.mismatched = 0;
            return (was != ClaimState::Held).then_some(ClaimAction::Held);
        }
        self.refused += 1;
        self.state = ClaimState::Claiming;
        Some(ClaimAction::Refused)
    }

    /// An output report (rad/s) against the command that should be driving it (rad/s) and ω_max.
    pub fn outputs(
        &mut self,
        reported: &[f64; 4],
        commanded: &[f64; 4],
        omega_max: f64,
    ) -> Option<ClaimAction> {
        if self.state != ClaimState::Held {
            return None;
        }
        let tol = self.cfg.match_tolerance * omega_max;
        let same = reported
            .iter()
            .zip(commanded)
            .all(|(r, c)| (r - c).abs() <= tol);
        if same {
            self.mismatched = 0;
            return None;
        }
        self.mismatched += 1;
        if self.mismatched < self.cfg.mismatch_reports {
            return None;
        }
        self.mismatched = 0;
        self.stale += 1;
        self.state = ClaimState::Claiming;
        self.sent_us = None;
        Some(ClaimAction::NotInEffect)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const CFG: TakeoverConfig = TakeoverConfig {
        command_timeout_s: 0.015,
        claim_timeout_s: 0.5,
    };
    const ME: Claimant = (1, 191);
    const MIX: [f64; 4] = [500.0; 4];
    const CMD: [f64; 4] = [600.0, 0.0, 600.0, 0.0];

    #[test]
    fn a_claimed_command_drives_the_motors_for_its_timeout_then_the_mixer_flies() {
        let mut t = Takeover::new(CFG);
        assert_eq!(t.output(0, true, &MIX).0, MIX);
        assert!(!t.command(0, ME, CMD), "no claim yet");
        assert_eq!(t.claim(0, ME, true), ClaimAnswer::Accepted);
        assert_eq!(t.claim(0, (1, 192), true), ClaimAnswer::DeniedTaken);
        assert!(t.command(10_000, ME, CMD));
        assert!(!t.command(10_000, (1, 192), MIX));
        assert_eq!(t.ignored, 2);
        // Fresh at 10 and 20 ms (age 0 and 10 ms < 15 ms), stale at 25 ms.
        assert_eq!(t.output(10_000, true, &MIX), (CMD, None));
        assert_eq!(t.output(20_000, true, &MIX), (CMD, None));
        assert_eq!(
            t.output(25_000, true, &MIX),
            (MIX, Some(TakeoverEvent::Stale))
        );
        assert!(t.command(30_000, ME, CMD));
        assert_eq!(
            t.output(30_000, true, &MIX),
            (CMD, Some(TakeoverEvent::Fresh))
        );
        // Half a second without a command: the claim lapses.
        assert_eq!(t.output(529_000, true, &MIX).1, Some(TakeoverEvent::Stale));
        assert_eq!(
            t.output(530_000, true, &MIX),
            (MIX, Some(TakeoverEvent::Lapsed))
        );
        assert_eq!(t.claimant(), None);
        assert!(!t.command(540_000, ME, CMD));
    }

    #[test]
    fn disarmed_refuses_and_ends_a_claim_and_a_release_hands_back() {
        let mut t = Takeover::new(CFG);
        assert_eq!(t.claim(0, ME, false), ClaimAnswer::DeniedDisarmed);
        assert_eq!(t.claim(0, ME, true), ClaimAnswer::Accepted);
        t.command(0, ME, CMD);
        assert_eq!(t.output(0, false, &MIX), (MIX, Some(TakeoverEvent::Lapsed)));
        assert_eq!(t.claim(0, ME, true), ClaimAnswer::Accepted);
        assert!(!t.release((1, 192)));
        assert!(t.release(ME));
        t.command(0, ME, CMD);
        assert_eq!(t.output(0, true, &MIX).0, MIX);
    }

    #[test]
    fn the_claimer_retries_unanswered_and_refused_claims_and_reclaims_when_outputs_differ() {
        let cfg = ClaimerConfig {
            retry_s: 0.1,
            mismatch_reports: 3,
            match_tolerance: 0.01,
        };
        let mut c = Claimer::new(cfg);
        assert_eq!(c.answer(true), None, "nothing asked");
        assert_eq!(c.step(0), Some(ClaimAction::SendClaim));
        assert_eq!(c.step(50_000), None);
        assert_eq!(c.step(100_000), Some(ClaimAction::SendClaim), "unanswered");
        assert_eq!(c.answer(false), Some(ClaimAction::Refused));
        assert_eq!(c.step(150_000), None);
        assert_eq!(c.step(200_000), Some(ClaimAction::SendClaim));
        assert_eq!(c.answer(true), Some(ClaimAction::Held));
        assert_eq!(c.answer(true), None, "a duplicate ACK says nothing");
        assert_eq!(c.step(210_000), None);
        // 9.4 rad/s is the tolerance at ω_max 940: within it matches.
        let near = [609.0, 0.0, 591.0, 0.0];
        for _ in 0..10 {
            assert_eq!(c.outputs(&near, &CMD, 940.0), None);
        }
        assert_eq!(c.outputs(&MIX, &CMD, 940.0), None);
        assert_eq!(c.outputs(&MIX, &CMD, 940.0), None);
        assert_eq!(c.outputs(&MIX, &CMD, 940.0), Some(ClaimAction::NotInEffect));
        assert_eq!(c.step(220_000), Some(ClaimAction::SendClaim), "at once");
        assert_eq!((c.claims_sent, c.refused, c.stale), (4, 1, 1));
    }
}
