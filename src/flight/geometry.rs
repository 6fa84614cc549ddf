//! Where the rotors are, which way they turn, and what the vehicle and its autopilot call them
//! (issue 12). The vehicle file's `[frame]` table; absent, the chapter's "+" (SPEC §1).
//!
//! **Internal motors** are the rotors in the order of this geometry: internal motor k and k+2 sit
//! across the hub from each other (1↔3, 2↔4, `Motor::opposite`), so a birotor pair is always
//! (1, 3) or (2, 4). Each rotor also has the **number** the vehicle's own documentation gives it
//! (texts to people) and the **output channel** (1-based) at which the autopilot or ESC expects
//! it: HIL_ACTUATOR_CONTROLS `controls[channel − 1]`, the ESC index, MAV_CMD_INJECT_FAILURE's motor.
//!
//! Angles are degrees clockwise from the nose seen from above (from +x_b towards +y_b, FRD; the
//! convention of ArduPilot's `AP_MotorsMatrix`). Spin is seen from above: a counter-clockwise
//! propeller's reaction torque on the body is +z_b (nose right), the chapter's motors 1 and 3.
use super::motor::Motor;
use crate::config::KeyError;
use serde::{Deserialize, Serialize};

/// `frame.type`: arm angles from a name.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FrameKind {
    /// Arms on the body axes. Internal 1 rear, 2 left, 3 front, 4 right (the chapter's).
    Plus,
    /// Arms at ±45° and ±135°. Internal 1 rear-left, 2 front-left, 3 front-right, 4 rear-right:
    /// the "+" turned 45° clockwise, so internal motor k of either frame flies the same way.
    X,
}

/// `frame.order`: the numbering, output channels and spin directions of a named convention.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MotorOrder {
    /// The chapter's: number = channel = internal motor; 1 and 3 counter-clockwise.
    Chapter,
    /// PX4's quad X / quad +: `src/lib/mixer/MultirotorMixer/geometries/quad_x.toml` and
    /// `quad_plus.toml`, the control allocator's `CA_ROTORn_*` of `ROMFS/px4fmu_common/init.d-posix/
    /// airframes/10040_sihsim_quadx` (rotor n is motor n+1 on output MAINn+1).
    /// X: 1 front-right CCW, 2 rear-left CCW, 3 front-left CW, 4 rear-right CW.
    /// +: 1 right CCW, 2 left CCW, 3 front CW, 4 rear CW.
    Px4,
    /// ArduPilot's `AP_Motors/AP_MotorsMatrix.cpp`, `setup_quad_matrix`, MOTOR_FRAME_TYPE_X and
    /// _PLUS (motor n on SERVOn): the same numbering and directions as PX4's for both frames.
    Ardupilot,
    /// ArduPilot's MOTOR_FRAME_TYPE_BF_X (Betaflight's quad X order, X frame only):
    /// 1 rear-right CW, 2 front-right CCW, 3 rear-left CCW, 4 front-left CW.
    Betaflight,
}

/// Propeller direction seen from above.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Spin {
    Ccw,
    Cw,
}

impl Spin {
    /// Sign of the reaction torque about z_b (FRD).
    pub fn sign(self) -> f64 {
        match self {
            Spin::Ccw => 1.0,
            Spin::Cw => -1.0,
        }
    }

    fn flipped(self) -> Spin {
        match self {
            Spin::Ccw => Spin::Cw,
            Spin::Cw => Spin::Ccw,
        }
    }
}

/// One rotor as the file writes it (internal order is the list's order).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RotorSpec {
    pub angle_deg: f64,
    /// Defaults to the vehicle's `arm_length_m`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub arm_length_m: Option<f64>,
    pub spin: Spin,
    /// The vehicle's own number for it (1-4).
    pub number: u8,
    /// Output channel, 1-based (1-4).
    pub channel: u8,
}

/// The vehicle file's `[frame]`: a named frame and order, or four explicit rotors.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FrameSpec {
    #[serde(rename = "type", default, skip_serializing_if = "Option::is_none")]
    pub kind: Option<FrameKind>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub order: Option<MotorOrder>,
    /// Every propeller turning the other way than `order` says (the birotor's spin flips).
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub reversed: bool,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rotors: Option<Vec<RotorSpec>>,
}

/// A resolved rotor.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rotor {
    pub angle_deg: f64,
    /// (cos, sin) of the angle; exact on the body axes, so the "+" map is the chapter's to the bit.
    pub dir: [f64; 2],
    pub arm_m: f64,
    pub spin: Spin,
    pub number: u8,
    pub channel: u8,
}

impl Rotor {
    /// Direction of the body torque its thrust gives, per newton: r × (−e3) / |r| = (−sin, cos).
    /// `0.0 - x` keeps an exact zero positive.
    pub fn torque_dir(&self) -> [f64; 2] {
        [0.0 - self.dir[1], self.dir[0]]
    }
}

/// The four rotors in internal order.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Geometry {
    pub rotors: [Rotor; 4],
}

/// (cos, sin) of an angle in degrees, exact at multiples of 90°.
fn unit(deg: f64) -> [f64; 2] {
    let r = deg.rem_euclid(360.0);
    if r == 0.0 {
        [1.0, 0.0]
    } else if r == 90.0 {
        [0.0, 1.0]
    } else if r == 180.0 {
        [-1.0, 0.0]
    } else if r == 270.0 {
        [0.0, -1.0]
    } else {
        let (s, c) = deg.to_radians().sin_cos();
        [c, s]
    }
}

impl FrameKind {
    /// Arm angles of the internal motors.
    pub fn angles_deg(self) -> [f64; 4] {
        match self {
            FrameKind::Plus => [180.0, -90.0, 0.0, 90.0],
            FrameKind::X => [-135.0, -45.0, 45.0, 135.0],
        }
    }
}

impl MotorOrder {
    /// (number = channel, spin) of each internal motor of `kind`.
    fn table(self, kind: FrameKind) -> Result<[(u8, Spin); 4], &'static str> {
        use Spin::{Ccw, Cw};
        Ok(match (self, kind) {
            (MotorOrder::Chapter, _) => [(1, Ccw), (2, Cw), (3, Ccw), (4, Cw)],
            // Internal 1 rear, 2 left, 3 front, 4 right: PX4/ArduPilot 4 rear CW, 2 left CCW,
            // 3 front CW, 1 right CCW.
            (MotorOrder::Px4 | MotorOrder::Ardupilot, FrameKind::Plus) => {
                [(4, Cw), (2, Ccw), (3, Cw), (1, Ccw)]
            }
            // Internal 1 rear-left, 2 front-left, 3 front-right, 4 rear-right: 2 CCW, 3 CW,
            // 1 CCW, 4 CW.
            (MotorOrder::Px4 | MotorOrder::Ardupilot, FrameKind::X) => {
                [(2, Ccw), (3, Cw), (1, Ccw), (4, Cw)]
            }
            // Betaflight: 3 rear-left CCW, 4 front-left CW, 2 front-right CCW, 1 rear-right CW.
            (MotorOrder::Betaflight, FrameKind::X) => [(3, Ccw), (4, Cw), (2, Ccw), (1, Cw)],
            (MotorOrder::Betaflight, FrameKind::Plus) => {
                return Err("betaflight is an X-frame order (frame.type = \"x\")")
            }
        })
    }
}

impl Geometry {
    /// The chapter's "+" (SPEC §1).
    pub fn chapter(arm_m: f64) -> Geometry {
        Self::build(FrameKind::Plus, MotorOrder::Chapter, false, arm_m).expect("chapter table")
    }

    fn build(
        kind: FrameKind,
        order: MotorOrder,
        reversed: bool,
        arm_m: f64,
    ) -> Result<Self, &'static str> {
        let table = order.table(kind)?;
        let angles = kind.angles_deg();
        let rotors = std::array::from_fn(|i| {
            let (number, spin) = table[i];
            Rotor {
                angle_deg: angles[i],
                dir: unit(angles[i]),
                arm_m,
                spin: if reversed { spin.flipped() } else { spin },
                number,
                channel: number,
            }
        });
        Ok(Geometry { rotors })
    }

    /// Resolve and check the `[frame]` table (keys named relative to the vehicle file).
    pub fn resolve(spec: Option<&FrameSpec>, arm_m: f64) -> Result<Geometry, KeyError> {
        let Some(spec) = spec else {
            return Ok(Self::chapter(arm_m));
        };
        let g = match &spec.rotors {
            Some(list) => {
                if spec.kind.is_some() || spec.order.is_some() {
                    return Err(KeyError::new(
                        "frame.rotors",
                        "give either explicit rotors or frame.type/frame.order, not both",
                    ));
                }
                if list.len() != 4 {
                    return Err(KeyError::new(
                        "frame.rotors",
                        format!("a quadrotor has 4 rotors, got {}", list.len()),
                    ));
                }
                let mut rotors = [Self::chapter(arm_m).rotors[0]; 4];
                for (i, r) in list.iter().enumerate() {
                    let key = |k: &str| format!("frame.rotors[{i}].{k}");
                    if !r.angle_deg.is_finite() {
                        return Err(KeyError::new(key("angle_deg"), "must be finite"));
                    }
                    let arm = r.arm_length_m.unwrap_or(arm_m);
                    crate::config::positive(&key("arm_length_m"), arm)?;
                    let spin = if spec.reversed {
                        r.spin.flipped()
                    } else {
                        r.spin
                    };
                    rotors[i] = Rotor {
                        angle_deg: r.angle_deg,
                        dir: unit(r.angle_deg),
                        arm_m: arm,
                        spin,
                        number: r.number,
                        channel: r.channel,
                    };
                }
                Geometry { rotors }
            }
            None => {
                let kind = spec.kind.unwrap_or(FrameKind::Plus);
                let order = spec.order.unwrap_or(MotorOrder::Chapter);
                Self::build(kind, order, spec.reversed, arm_m)
                    .map_err(|m| KeyError::new("frame.order", m))?
            }
        };
        g.check()?;
        Ok(g)
    }

    /// What a birotor and the quadrotor mixer need of the rotors.
    fn check(&self) -> Result<(), KeyError> {
        let key = |i: usize, k: &str| format!("frame.rotors[{i}].{k}");
        for (what, pick) in [("number", 0usize), ("channel", 1)] {
            let mut seen = [false; 4];
            for (i, r) in self.rotors.iter().enumerate() {
                let n = if pick == 0 { r.number } else { r.channel };
                if !(1..=4).contains(&n) || seen[usize::from(n - 1)] {
                    return Err(KeyError::new(
                        key(i, what),
                        format!("{what}s must be 1-4, each once; got {n}"),
                    ));
                }
                seen[usize::from(n - 1)] = true;
            }
        }
        for i in 0..2 {
            let (a, b) = (&self.rotors[i], &self.rotors[i + 2]);
            let across = (b.angle_deg - a.angle_deg - 180.0).rem_euclid(360.0);
            if across.min(360.0 - across) > 1e-9 {
                return Err(KeyError::new(
                    key(i + 2, "angle_deg"),
                    format!(
                        "rotor {} must sit across the hub from rotor {} (180° apart): a birotor \
                         pair's thrusts must not torque the axis it cannot control",
                        i + 3,
                        i + 1
                    ),
                ));
            }
            if a.arm_m != b.arm_m {
                return Err(KeyError::new(
                    key(i + 2, "arm_length_m"),
                    format!(
                        "must equal rotor {}'s: the pair is symmetric about the hub",
                        i + 1
                    ),
                ));
            }
            if a.spin != b.spin {
                return Err(KeyError::new(
                    key(i + 2, "spin"),
                    format!(
                        "must be rotor {}'s: opposite rotors turn the same way",
                        i + 1
                    ),
                ));
            }
        }
        if self.rotors[0].spin == self.rotors[1].spin {
            return Err(KeyError::new(
                key(1, "spin"),
                "the two pairs must turn opposite ways, or the quadrotor cannot hold yaw",
            ));
        }
        // The two pairs' torque axes must span the plane for the quadrotor mixer.
        let [c0, s0] = self.rotors[0].dir;
        let [c1, s1] = self.rotors[1].dir;
        if (c0 * s1 - s0 * c1).abs() < 0.2 {
            return Err(KeyError::new(
                key(1, "angle_deg"),
                "the two pairs' arms are (nearly) parallel: roll and pitch cannot both be torqued",
            ));
        }
        Ok(())
    }

    pub fn rotor(&self, m: Motor) -> &Rotor {
        &self.rotors[m.index()]
    }

    /// The internal motor with the vehicle's number `n`.
    pub fn by_number(&self, n: u8) -> Option<Motor> {
        Motor::ALL.into_iter().find(|m| self.rotor(*m).number == n)
    }

    /// The internal motor on output channel `ch` (1-based).
    pub fn by_channel(&self, ch: u8) -> Option<Motor> {
        Motor::ALL
            .into_iter()
            .find(|m| self.rotor(*m).channel == ch)
    }

    /// The vehicle's number of internal motor `m`.
    pub fn number(&self, m: Motor) -> u8 {
        self.rotor(m).number
    }

    /// 0-based channel index of internal motor `m`.
    pub fn channel_index(&self, m: Motor) -> usize {
        usize::from(self.rotor(m).channel - 1)
    }

    /// Internal-order values → channel order.
    pub fn to_channels<T: Copy>(&self, internal: &[T; 4]) -> [T; 4] {
        let mut out = *internal;
        for m in Motor::ALL {
            out[self.channel_index(m)] = internal[m.index()];
        }
        out
    }

    /// Channel-order values → internal order.
    pub fn from_channels<T: Copy>(&self, channels: &[T; 4]) -> [T; 4] {
        std::array::from_fn(|i| channels[self.channel_index(Motor::ALL[i])])
    }

    /// Whether channel order is internal order (the chapter's numbering).
    pub fn is_identity(&self) -> bool {
        Motor::ALL
            .iter()
            .all(|m| self.channel_index(*m) == m.index())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn x(order: MotorOrder) -> Geometry {
        let spec = FrameSpec {
            kind: Some(FrameKind::X),
            order: Some(order),
            ..FrameSpec::default()
        };
        Geometry::resolve(Some(&spec), 0.225).expect("valid")
    }

    #[test]
    fn the_presets_put_the_autopilots_numbers_where_their_references_do() {
        // PX4 quad_x.toml / ArduPilot MOTOR_FRAME_TYPE_X: 1 FR CCW, 2 RL CCW, 3 FL CW, 4 RR CW.
        for order in [MotorOrder::Px4, MotorOrder::Ardupilot] {
            let g = x(order);
            let want = [
                (1, 45.0, Spin::Ccw),
                (2, -135.0, Spin::Ccw),
                (3, -45.0, Spin::Cw),
                (4, 135.0, Spin::Cw),
            ];
            for (n, angle, spin) in want {
                let r = g.rotor(g.by_number(n).unwrap());
                assert_eq!((r.angle_deg - angle).rem_euclid(360.0), 0.0, "motor {n}");
                assert_eq!(r.spin, spin, "motor {n}");
                assert_eq!(r.channel, n);
            }
        }
        // Betaflight: 1 RR CW, 2 FR CCW, 3 RL CCW, 4 FL CW.
        let g = x(MotorOrder::Betaflight);
        for (n, angle, spin) in [
            (1, 135.0, Spin::Cw),
            (2, 45.0, Spin::Ccw),
            (3, -135.0, Spin::Ccw),
            (4, -45.0, Spin::Cw),
        ] {
            let r = g.rotor(g.by_number(n).unwrap());
            assert_eq!((r.angle_deg - angle).rem_euclid(360.0), 0.0, "motor {n}");
            assert_eq!(r.spin, spin, "motor {n}");
        }
        // PX4 quad_plus.toml: 1 right CCW, 2 left CCW, 3 front CW, 4 rear CW.
        let spec = FrameSpec {
            kind: Some(FrameKind::Plus),
            order: Some(MotorOrder::Px4),
            ..FrameSpec::default()
        };
        let g = Geometry::resolve(Some(&spec), 0.2).unwrap();
        for (n, angle, spin) in [
            (1, 90.0, Spin::Ccw),
            (2, -90.0, Spin::Ccw),
            (3, 0.0, Spin::Cw),
            (4, 180.0, Spin::Cw),
        ] {
            let r = g.rotor(g.by_number(n).unwrap());
            assert_eq!((r.angle_deg - angle).rem_euclid(360.0), 0.0, "motor {n}");
            assert_eq!(r.spin, spin, "motor {n}");
        }
    }

    #[test]
    fn channels_round_trip_and_the_chapter_is_the_identity() {
        let g = x(MotorOrder::Betaflight);
        let v = [10, 20, 30, 40];
        assert_eq!(g.from_channels(&g.to_channels(&v)), v);
        assert!(!g.is_identity());
        assert!(Geometry::chapter(0.21).is_identity());
        for m in Motor::ALL {
            assert_eq!(g.by_channel(g.rotor(m).channel), Some(m));
        }
    }

    #[test]
    fn bad_frames_are_refused_naming_the_key() {
        let rotor = |angle_deg, spin, n| RotorSpec {
            angle_deg,
            arm_length_m: None,
            spin,
            number: n,
            channel: n,
        };
        let mut spec = FrameSpec {
            rotors: Some(vec![
                rotor(180.0, Spin::Ccw, 1),
                rotor(-90.0, Spin::Cw, 2),
                rotor(0.0, Spin::Ccw, 3),
                rotor(90.0, Spin::Cw, 4),
            ]),
            ..FrameSpec::default()
        };
        assert_eq!(
            Geometry::resolve(Some(&spec), 0.21),
            Ok(Geometry::chapter(0.21))
        );
        let list = spec.rotors.as_mut().unwrap();
        list[2].angle_deg = 10.0;
        assert_eq!(
            Geometry::resolve(Some(&spec), 0.21).unwrap_err().key,
            "frame.rotors[2].angle_deg"
        );
        let list = spec.rotors.as_mut().unwrap();
        list[2].angle_deg = 0.0;
        list[3].spin = Spin::Ccw;
        assert_eq!(
            Geometry::resolve(Some(&spec), 0.21).unwrap_err().key,
            "frame.rotors[3].spin"
        );
        let list = spec.rotors.as_mut().unwrap();
        list[3].spin = Spin::Cw;
        list[3].channel = 1;
        assert_eq!(
            Geometry::resolve(Some(&spec), 0.21).unwrap_err().key,
            "frame.rotors[3].channel"
        );
        let bf_plus = FrameSpec {
            kind: Some(FrameKind::Plus),
            order: Some(MotorOrder::Betaflight),
            ..FrameSpec::default()
        };
        assert_eq!(
            Geometry::resolve(Some(&bf_plus), 0.21).unwrap_err().key,
            "frame.order"
        );
    }
}
