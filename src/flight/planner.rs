//! Reference trajectories: 7th-order polynomial segments with position, velocity, acceleration and
//! jerk given at both ends, followed by a hold or a constant-velocity descent.
use super::reference::Reference;
use crate::config::{positive, KeyError, Validate};
use nalgebra::{Matrix4, Vector3, Vector4};
use serde::{Deserialize, Serialize};

/// Position and its first three derivatives at one instant.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Boundary {
    pub position: Vector3<f64>,
    pub velocity: Vector3<f64>,
    pub acceleration: Vector3<f64>,
    pub jerk: Vector3<f64>,
}

impl Boundary {
    pub fn rest(position: Vector3<f64>) -> Self {
        Self {
            position,
            ..Default::default()
        }
    }
}

/// One 7th-order segment; coefficients are in normalised time τ = (t − t0)/T.
#[derive(Debug, Clone, PartialEq)]
pub struct Segment {
    pub start_s: f64,
    pub duration_s: f64,
    c: [Vector3<f64>; 8],
}

/// What follows the last segment.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Tail {
    Hold,
    /// Constant velocity from the last segment's end (its end velocity must equal this).
    Ramp(Vector3<f64>),
}

impl Segment {
    pub fn new(start_s: f64, duration_s: f64, from: &Boundary, to: &Boundary) -> Self {
        let t = duration_s;
        let mut c = [Vector3::zeros(); 8];
        c[0] = from.position;
        c[1] = from.velocity * t;
        c[2] = from.acceleration * (t * t / 2.0);
        c[3] = from.jerk * (t * t * t / 6.0);
        // End conditions at τ = 1 for c4..c7: rows are d^k/dτ^k of τ^4..τ^7.
        let m = Matrix4::new(
            1.0, 1.0, 1.0, 1.0, //
            4.0, 5.0, 6.0, 7.0, //
            12.0, 20.0, 30.0, 42.0, //
            24.0, 60.0, 120.0, 210.0,
        );
        // A fixed, invertible matrix (det = 144).
        let minv = m.try_inverse().unwrap_or_else(Matrix4::identity);
        #[allow(clippy::needless_range_loop)] // axis indexes several arrays at once
        for axis in 0..3 {
            let (c0, c1, c2, c3) = (c[0][axis], c[1][axis], c[2][axis], c[3][axis]);
            let rhs = Vector4::new(
                to.position[axis] - (c0 + c1 + c2 + c3),
                to.velocity[axis] * t - (c1 + 2.0 * c2 + 3.0 * c3),
                to.acceleration[axis] * t * t - (2.0 * c2 + 6.0 * c3),
                to.jerk[axis] * t * t * t - 6.0 * c3,
            );
            let x = minv * rhs;
            for k in 0..4 {
                c[4 + k][axis] = x[k];
            }
        }
        Self {
            start_s,
            duration_s,
            c,
        }
    }

    pub fn end_s(&self) -> f64 {
        self.start_s + self.duration_s
    }

    /// Position, velocity, acceleration and jerk at time `t` (clamped into the segment).
    pub fn eval(&self, t: f64) -> Boundary {
        let tt = self.duration_s;
        let tau = ((t - self.start_s) / tt).clamp(0.0, 1.0);
        let c = &self.c;
        let mut p = c[7];
        let mut v = c[7] * 7.0;
        let mut a = c[7] * 42.0;
        let mut j = c[7] * 210.0;
        for k in (0..7).rev() {
            p = p * tau + c[k];
            if k >= 1 {
                v = v * tau + c[k] * k as f64;
            }
            if k >= 2 {
                a = a * tau + c[k] * (k * (k - 1)) as f64;
            }
            if k >= 3 {
                j = j * tau + c[k] * (k * (k - 1) * (k - 2)) as f64;
            }
        }
        Boundary {
            position: p,
            velocity: v / tt,
            acceleration: a / (tt * tt),
            jerk: j / (tt * tt * tt),
        }
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct Trajectory {
    segments: Vec<Segment>,
    tail: Tail,
    end: Boundary,
}

impl Trajectory {
    /// Segments through `waypoints` (each reached at rest unless given otherwise), then the tail.
    pub fn new(start_s: f64, from: Boundary, legs: &[(f64, Boundary)], tail: Tail) -> Self {
        let mut t = start_s;
        let mut prev = from;
        let mut segments = Vec::with_capacity(legs.len());
        for (dur, to) in legs {
            segments.push(Segment::new(t, *dur, &prev, to));
            t += dur;
            prev = *to;
        }
        let end = match segments.last() {
            Some(s) => s.eval(s.end_s()),
            None => Boundary::rest(from.position),
        };
        Self {
            segments,
            tail,
            end: Boundary {
                jerk: Vector3::zeros(),
                ..end
            },
        }
    }

    pub fn hold(position: Vector3<f64>) -> Self {
        Self::new(0.0, Boundary::rest(position), &[], Tail::Hold)
    }

    pub fn end_s(&self) -> f64 {
        self.segments.last().map(|s| s.end_s()).unwrap_or(0.0)
    }

    /// Where the segments end (the hold point, or where the ramp starts).
    pub fn end(&self) -> &Boundary {
        &self.end
    }

    pub fn segments(&self) -> &[Segment] {
        &self.segments
    }

    pub fn tail(&self) -> Tail {
        self.tail
    }

    pub fn eval(&self, t: f64) -> Boundary {
        for s in &self.segments {
            if t < s.end_s() {
                return s.eval(t);
            }
        }
        match self.tail {
            Tail::Hold => Boundary::rest(self.end.position),
            Tail::Ramp(v) => Boundary {
                position: self.end.position + v * (t - self.end_s()).max(0.0),
                velocity: v,
                ..Default::default()
            },
        }
    }

    pub fn reference(&self, t: f64) -> Reference {
        let b = self.eval(t);
        Reference {
            position: b.position,
            velocity: b.velocity,
            acceleration: b.acceleration,
        }
    }
}

/// Limits of the emergency landing plan.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LandingLimits {
    pub max_horizontal_accel_m_s2: f64,
    pub max_vertical_speed_m_s: f64,
    /// Height above the ground at which the approach segment ends at rest.
    pub approach_height_m: f64,
    pub descent_speed_m_s: f64,
    /// Time to blend from rest into the descent speed.
    pub descent_blend_s: f64,
    /// Shortest approach segment, however close the vehicle already is.
    pub min_duration_s: f64,
    /// The vertical part of the stop brakes as if at this deceleration (it rises or sinks
    /// v²/2a, not v·t/2 over the horizontal stop's whole duration t): a vehicle climbing when
    /// the plan is made does not go on climbing for seconds. None: v·t/2.
    #[serde(default)]
    pub stop_vertical_accel_m_s2: Option<f64>,
    /// Descend to the approach point at `max_vertical_speed_m_s` (blend in, cruise, blend out,
    /// each blend `descent_blend_s` × 2) instead of one shortest segment, whose peak speed is
    /// reached only for an instant: from 30 m that segment takes about twice as long.
    #[serde(default)]
    pub cruise: bool,
}

impl Validate for LandingLimits {
    fn validate(&self) -> Result<(), KeyError> {
        positive("max_horizontal_accel_m_s2", self.max_horizontal_accel_m_s2)?;
        crate::config::speed("max_vertical_speed_m_s", self.max_vertical_speed_m_s)?;
        positive("approach_height_m", self.approach_height_m)?;
        crate::config::speed("descent_speed_m_s", self.descent_speed_m_s)?;
        crate::config::positive_duration("descent_blend_s", self.descent_blend_s)?;
        if let Some(a) = self.stop_vertical_accel_m_s2 {
            positive("stop_vertical_accel_m_s2", a)?;
        }
        crate::config::positive_duration("min_duration_s", self.min_duration_s)
    }
}

/// The emergency landing, in two legs from the current position and velocity: first stop
/// horizontally (holding altitude), then descend to rest `approach_height_m` above the ground; each
/// the shortest 7th-order segment within the limits. Then, if `descend`, a blended descent at
/// `descent_speed_m_s` that goes on until the vehicle stops it by touching down.
///
/// The horizontal limit is on what the thrust must supply, `a + (Fp/m)·v` (`drag_per_mass` is
/// Fp/m per axis), since the tilt follows that and not the acceleration alone. The stop starts
/// with the deceleration drag gives at zero tilt (a = 0 would ask the thrust to hold the speed
/// against drag) and ends where drag alone would bring the vehicle to rest, `v·m/Fp`, or sooner
/// on a short stop.
pub fn emergency_landing(
    start_s: f64,
    position: Vector3<f64>,
    velocity: Vector3<f64>,
    ground_z_m: f64,
    drag_per_mass: Vector3<f64>,
    limits: &LandingLimits,
    descend: bool,
) -> Trajectory {
    let drag_accel = -drag_per_mass.component_mul(&velocity);
    let from = Boundary {
        position,
        velocity,
        acceleration: Vector3::new(drag_accel.x, drag_accel.y, 0.0),
        ..Default::default()
    };
    // A start already faster vertically than the limit (a vehicle still sinking from its
    // recovery) bounds the plan by its own speed: no duration could meet the limit otherwise.
    // (5 % above it: the segment starts exactly at that speed, and a rounding above it would fail
    // every duration, leaving a plan hundreds of seconds long.)
    let max_vz = limits.max_vertical_speed_m_s.max(velocity.z.abs() * 1.05);
    let within = |seg: &Segment| {
        (0..=200).all(|k| {
            let b = seg.eval(seg.start_s + seg.duration_s * k as f64 / 200.0);
            let force = b.acceleration + drag_per_mass.component_mul(&b.velocity);
            force.xy().norm() <= limits.max_horizontal_accel_m_s2 && b.velocity.z.abs() <= max_vz
        })
    };
    let stop_at = |t: f64| {
        let coast = |k: f64| {
            if k > 0.0 {
                (t / 2.0).min(1.0 / k)
            } else {
                t / 2.0
            }
        };
        Boundary::rest(Vector3::new(
            position.x + velocity.x * coast(drag_per_mass.x),
            position.y + velocity.y * coast(drag_per_mass.y),
            position.z
                + velocity.z
                    * match limits.stop_vertical_accel_m_s2 {
                        Some(a) => (t / 2.0).min(velocity.z.abs() / (2.0 * a)),
                        None => t / 2.0,
                    },
        ))
    };
    let t_stop = shortest(limits.min_duration_s, |t| {
        within(&Segment::new(0.0, t, &from, &stop_at(t)))
    });
    let stop = stop_at(t_stop);
    let mut approach = stop;
    approach.position.z = ground_z_m - limits.approach_height_m;
    let t_down = shortest(limits.min_duration_s, |t| {
        within(&Segment::new(0.0, t, &stop, &approach))
    });
    let drop = approach.position.z - stop.position.z;
    let vc = limits.max_vertical_speed_m_s * drop.signum();
    let tb = 2.0 * limits.descent_blend_s;
    let mut legs = if limits.cruise && drop.abs() > vc.abs() * tb * 2.0 {
        // Blends cover v·tb/2 each; the cruise the rest at the constant speed.
        let at = |z: f64, v: f64| Boundary {
            position: Vector3::new(stop.position.x, stop.position.y, z),
            velocity: Vector3::new(0.0, 0.0, v),
            ..Default::default()
        };
        let z1 = stop.position.z + vc * tb / 2.0;
        let z2 = approach.position.z - vc * tb / 2.0;
        vec![
            (t_stop, stop),
            (tb, at(z1, vc)),
            ((z2 - z1) / vc, at(z2, vc)),
            (tb, approach),
        ]
    } else {
        vec![(t_stop, stop), (t_down, approach)]
    };
    let tail = if descend {
        let v = Vector3::new(0.0, 0.0, limits.descent_speed_m_s);
        let tb = limits.descent_blend_s;
        legs.push((
            tb,
            Boundary {
                position: approach.position + v * (tb / 2.0),
                velocity: v,
                ..Default::default()
            },
        ));
        Tail::Ramp(v)
    } else {
        Tail::Hold
    };
    Trajectory::new(start_s, from, &legs, tail)
}

/// The shortest duration from `min` up that `fits` (which must hold for all longer ones).
fn shortest(min: f64, fits: impl Fn(f64) -> bool) -> f64 {
    let (mut lo, mut hi) = (min, min);
    while !fits(hi) && hi < 600.0 {
        lo = hi;
        hi *= 2.0;
    }
    if hi > lo {
        for _ in 0..40 {
            let mid = 0.5 * (lo + hi);
            if fits(mid) {
                hi = mid;
            } else {
                lo = mid;
            }
        }
    }
    hi
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: &Vector3<f64>, b: &Vector3<f64>, tol: f64) -> bool {
        (a - b).norm() <= tol
    }

    #[test]
    fn boundary_conditions_hold_at_both_ends() {
        let from = Boundary {
            position: Vector3::new(1.0, -2.0, -3.0),
            velocity: Vector3::new(2.0, 0.5, -0.3),
            acceleration: Vector3::new(-0.4, 0.2, 0.1),
            jerk: Vector3::new(0.3, -0.1, 0.05),
        };
        let to = Boundary {
            position: Vector3::new(-4.0, 2.0, -0.5),
            velocity: Vector3::new(0.0, 0.1, 0.3),
            acceleration: Vector3::new(0.1, 0.0, 0.0),
            jerk: Vector3::new(0.0, 0.02, 0.0),
        };
        let s = Segment::new(5.0, 7.0, &from, &to);
        let a = s.eval(5.0);
        let b = s.eval(12.0);
        for (x, y) in [(a, from), (b, to)] {
            assert!(close(&x.position, &y.position, 1e-12));
            assert!(close(&x.velocity, &y.velocity, 1e-12));
            assert!(close(&x.acceleration, &y.acceleration, 1e-12));
            assert!(close(&x.jerk, &y.jerk, 1e-12));
        }
    }

    #[test]
    fn rest_to_rest_is_the_chapter_polynomial() {
        let p0 = Vector3::new(1.0, 1.5, -4.0);
        let p1 = Vector3::new(0.0, 0.0, -0.5);
        let s = Segment::new(0.0, 20.0, &Boundary::rest(p0), &Boundary::rest(p1));
        for k in 0..=40 {
            let tau: f64 = k as f64 / 40.0;
            let sigma =
                35.0 * tau.powi(4) - 84.0 * tau.powi(5) + 70.0 * tau.powi(6) - 20.0 * tau.powi(7);
            let want = p0 + (p1 - p0) * sigma;
            assert!(close(&s.eval(20.0 * tau).position, &want, 1e-12));
        }
    }

    #[test]
    fn derivatives_are_consistent() {
        let from = Boundary {
            velocity: Vector3::new(2.0, 0.0, 0.0),
            ..Boundary::rest(Vector3::new(0.0, 0.0, -4.0))
        };
        let s = Segment::new(
            0.0,
            6.0,
            &from,
            &Boundary::rest(Vector3::new(6.0, 0.0, -0.5)),
        );
        let h = 1e-5;
        for k in 1..60 {
            let t = k as f64 * 0.1;
            let (a, b, c) = (s.eval(t - h), s.eval(t), s.eval(t + h));
            assert!(close(
                &((c.position - a.position) / (2.0 * h)),
                &b.velocity,
                1e-6
            ));
            assert!(close(
                &((c.velocity - a.velocity) / (2.0 * h)),
                &b.acceleration,
                1e-6
            ));
            assert!(close(
                &((c.acceleration - a.acceleration) / (2.0 * h)),
                &b.jerk,
                1e-6
            ));
        }
    }

    #[test]
    fn trajectory_holds_then_ramps() {
        let t = Trajectory::new(
            0.0,
            Boundary::rest(Vector3::zeros()),
            &[(2.0, Boundary::rest(Vector3::new(1.0, 0.0, 0.0)))],
            Tail::Hold,
        );
        assert_eq!(t.eval(10.0).position, Vector3::new(1.0, 0.0, 0.0));
        let limits = LandingLimits {
            max_horizontal_accel_m_s2: 1.5,
            max_vertical_speed_m_s: 1.0,
            approach_height_m: 0.5,
            descent_speed_m_s: 0.3,
            descent_blend_s: 1.0,
            min_duration_s: 2.0,
            stop_vertical_accel_m_s2: None,
            cruise: false,
        };
        let e = emergency_landing(
            3.0,
            Vector3::new(0.0, 0.0, -4.0),
            Vector3::new(2.0, 0.0, 0.0),
            0.0,
            Vector3::zeros(),
            &limits,
            true,
        );
        for seg in &e.segments()[..2] {
            let mut amax = 0.0f64;
            let mut vzmax = 0.0f64;
            for k in 0..=1000 {
                let b = seg.eval(seg.start_s + seg.duration_s * k as f64 / 1000.0);
                amax = amax.max(b.acceleration.xy().norm());
                vzmax = vzmax.max(b.velocity.z.abs());
            }
            assert!(
                amax <= 1.5 * 1.001 && vzmax <= 1.0 * 1.001,
                "amax {amax} vzmax {vzmax}"
            );
            // The shortest duration: one limit is reached to within the bisection's resolution.
            assert!(
                amax > 1.5 * 0.98 || vzmax > 0.98,
                "amax {amax} vzmax {vzmax}"
            );
        }
        let first = &e.segments()[0];
        assert!((first.eval(3.0).velocity - Vector3::new(2.0, 0.0, 0.0)).norm() < 1e-12);
        let approach = &e.segments()[1];
        assert!((approach.eval(approach.end_s()).position.z + 0.5).abs() < 1e-9);
        assert!(
            (e.end().position.z + 0.35).abs() < 1e-9,
            "blended into the descent"
        );
        let late = e.eval(e.end_s() + 2.0);
        assert!((late.velocity.z - 0.3).abs() < 1e-12);
        assert!((late.position.z - (e.end().position.z + 0.6)).abs() < 1e-9);
    }
}
#[cfg(test)]
mod realistic_starts {
    use super::*;

    /// A vehicle still sinking a little faster than the limit when the plan is made (seen in the
    /// campaign, seed 424242 run 123): the stop must stay a few seconds, not run for minutes.
    #[test]
    fn a_start_at_the_vertical_limit_plans_a_short_stop() {
        let limits = LandingLimits {
            max_horizontal_accel_m_s2: 2.0,
            max_vertical_speed_m_s: 0.7,
            approach_height_m: 0.5,
            descent_speed_m_s: 0.3,
            descent_blend_s: 1.0,
            min_duration_s: 3.0,
            stop_vertical_accel_m_s2: Some(2.0),
            cruise: true,
        };
        let k = Vector3::new(1.0, 1.0, 4.0);
        for vz in (0..600).map(|i| 0.5 + i as f64 * 0.001) {
            let t = emergency_landing(
                0.0,
                Vector3::new(-20.23, 27.17, -6.57),
                Vector3::new(-0.66, -0.10, vz),
                0.0,
                k,
                &limits,
                true,
            );
            let stop = &t.segments()[0];
            assert!(
                stop.duration_s < 10.0,
                "vz {vz}: stop of {} s",
                stop.duration_s
            );
        }
    }
}
