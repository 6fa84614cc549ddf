//! The monitor role beside an autopilot (issue 13): the autopilot's reported motor outputs feed
//! the supervisor, and from a failure on the motors are claimed under the take-over contract
//! (`flight::takeover`), retried on its terms.
use super::{loud, Dest, Node, Outbox};
use crate::flight::supervisor::NominalRole;
use crate::flight::takeover::ClaimAction;
use crate::link::convert::{lift_time_u32, speeds_from_servo_output_raw, TAKEOVER_COMMAND};
use crate::link::dialect::{
    MavResult, MavSeverity, COMMAND_ACK_DATA, COMMAND_LONG_DATA, SERVO_OUTPUT_RAW_DATA,
};
use crate::link::gcs::status_text;
use crate::link::{LinkName, MavMessage};

impl Node {
    fn monitoring(&self) -> bool {
        self.sup.config().nominal == NominalRole::Monitor
    }

    /// SERVO_OUTPUT_RAW from the vehicle: its motor outputs through the vehicle's PWM map.
    pub(super) fn on_servo_outputs(&mut self, m: &SERVO_OUTPUT_RAW_DATA, out: &mut Outbox) {
        let omega_max = self.cfg.vehicle.max_rotor_speed_rad_s;
        let Some(map) = self.cfg.vehicle.pwm else {
            self.counters.out_bad += 1;
            if loud(self.counters.out_bad) {
                tracing::warn!(
                    "SERVO_OUTPUT_RAW ignored: the vehicle file has no [pwm] map ({} so far)",
                    self.counters.out_bad
                );
            }
            return;
        };
        let (stamp, speeds) = match speeds_from_servo_output_raw(m, &map, omega_max) {
            Ok((stamp, wire)) => (stamp, self.channels.from_wire(&wire)),
            Err(e) => {
                self.counters.out_bad += 1;
                if loud(self.counters.out_bad) {
                    tracing::warn!(
                        "SERVO_OUTPUT_RAW dropped ({} so far): {e}",
                        self.counters.out_bad
                    );
                }
                return;
            }
        };
        self.counters.out_ok += 1;
        if !self.monitoring() {
            return;
        }
        // Onto the core's time line, as the newest state's stamp maps onto it.
        let t = lift_time_u32(stamp, self.vehicle_us);
        let core = (i128::from(t) + i128::from(self.core_us) - i128::from(self.vehicle_us))
            .clamp(0, i128::from(u64::MAX)) as u64;
        self.sup.on_outputs(core, speeds);
        let ours = *self.sup.last_command();
        let Some(c) = self.claimer.as_mut() else {
            return;
        };
        if !ours.send {
            return;
        }
        if c.outputs(&speeds, &ours.speeds, omega_max) == Some(ClaimAction::NotInEffect) {
            let n = c.stale;
            if loud(n) {
                tracing::warn!("override not in effect ({n} so far): claiming again");
            }
            out.push(
                Dest::Link(LinkName::Gcs),
                status_text(
                    MavSeverity::MAV_SEVERITY_WARNING,
                    "override not in effect: claiming again",
                ),
            );
        }
    }

    /// After a step that sends: claim the motors when due (monitor role only).
    pub(super) fn claim_if_due(&mut self, out: &mut Outbox) {
        if !self.monitoring() {
            return;
        }
        let core = self.core_us;
        let id = self.cfg.identity;
        let dest = self.vehicle_dest();
        let Some(c) = self.claimer.as_mut() else {
            return;
        };
        if c.step(core) != Some(ClaimAction::SendClaim) {
            return;
        }
        let n = c.claims_sent;
        if n == 1 {
            tracing::warn!("claiming the motors from the autopilot");
        } else if loud(n) {
            tracing::warn!("claiming the motors again ({n} claims so far)");
        }
        let m = MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            param1: 1.0,
            param2: 0.0,
            param3: 0.0,
            param4: 0.0,
            param5: 0.0,
            param6: 0.0,
            param7: 0.0,
            command: TAKEOVER_COMMAND,
            target_system: id.vehicle_system_id,
            target_component: id.vehicle_component_id,
            confirmation: (n - 1).min(255) as u8,
        });
        out.push(dest, m);
    }

    /// COMMAND_ACK from the vehicle: the answer to our claim (others are not ours to judge).
    /// Whether it was one.
    pub(super) fn on_vehicle_ack(&mut self, a: &COMMAND_ACK_DATA, out: &mut Outbox) -> bool {
        if a.command != TAKEOVER_COMMAND || !self.for_us(a.target_system, a.target_component) {
            return false;
        }
        self.counters.ovr_ack += 1;
        let Some(c) = self.claimer.as_mut() else {
            return true;
        };
        let accepted = a.result == MavResult::MAV_RESULT_ACCEPTED;
        let (sev, text) = match c.answer(accepted) {
            Some(ClaimAction::Held) => (MavSeverity::MAV_SEVERITY_NOTICE, "motors claimed"),
            Some(ClaimAction::Refused) => {
                let n = c.refused;
                if !loud(n) {
                    return true;
                }
                tracing::warn!("claim refused ({:?}, {n} so far): retrying", a.result);
                (MavSeverity::MAV_SEVERITY_WARNING, "claim refused: retrying")
            }
            _ => return true,
        };
        tracing::info!("{text}");
        out.push(Dest::Link(LinkName::Gcs), status_text(sev, text));
        true
    }

    /// The monitor role's counters for the ground station (claims sent, refused, stale).
    pub(super) fn claim_counters(&self) -> [(&'static str, u64); 3] {
        let (sent, refused, stale) = self
            .claimer
            .as_ref()
            .map_or((0, 0, 0), |c| (c.claims_sent, c.refused, c.stale));
        [
            ("ovr_claim", sent),
            ("ovr_refuse", refused),
            ("ovr_stale", stale),
        ]
    }
}
