//! A motor of the quadrotor: the one place where "motors are numbered 1-4" is checked.
//!
//! Motor 3 front (+x_b), 1 rear, 2 left (−y_b), 4 right; array index i holds motor i+1.
//! Configs and texts use the number, arrays the index; a `Motor` is both, valid by construction.
use serde::{Deserialize, Serialize};
use std::fmt;

#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(try_from = "u8", into = "u8")]
pub struct Motor(u8);

/// A motor number outside 1-4.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct NotAMotor(pub i64);

impl fmt::Display for NotAMotor {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "motors are numbered 1-4, got {}", self.0)
    }
}

impl std::error::Error for NotAMotor {}

impl Motor {
    /// All four, in index order.
    pub const ALL: [Motor; 4] = [Motor(1), Motor(2), Motor(3), Motor(4)];

    /// The motor numbered `number` (1-4).
    pub fn new(number: u8) -> Result<Motor, NotAMotor> {
        if (1..=4).contains(&number) {
            Ok(Motor(number))
        } else {
            Err(NotAMotor(i64::from(number)))
        }
    }

    /// The motor at array index `index` (0-3).
    pub fn from_index(index: usize) -> Result<Motor, NotAMotor> {
        match u8::try_from(index) {
            Ok(i) if i < 4 => Ok(Motor(i + 1)),
            _ => Err(NotAMotor(i64::try_from(index).map_or(i64::MAX, |i| i + 1))),
        }
    }

    /// 0-based array index.
    pub fn index(self) -> usize {
        usize::from(self.0 - 1)
    }

    /// 1-based motor number.
    pub fn number(self) -> u8 {
        self.0
    }

    /// The motor on the same axis across the hub (1↔3, 2↔4).
    pub fn opposite(self) -> Motor {
        Motor((self.0 + 1) % 4 + 1)
    }
}

impl TryFrom<u8> for Motor {
    type Error = NotAMotor;
    fn try_from(number: u8) -> Result<Self, NotAMotor> {
        Motor::new(number)
    }
}

impl From<Motor> for u8 {
    fn from(m: Motor) -> u8 {
        m.0
    }
}

impl fmt::Display for Motor {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        self.0.fmt(f)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn numbers_and_indices_agree_and_only_1_to_4_exist() {
        for (i, m) in Motor::ALL.iter().enumerate() {
            assert_eq!(m.index(), i);
            assert_eq!(usize::from(m.number()), i + 1);
            assert_eq!(Motor::from_index(i), Ok(*m));
            assert_eq!(Motor::new(m.number()), Ok(*m));
            assert_eq!(m.opposite().opposite(), *m);
            assert_ne!(m.opposite(), *m);
        }
        assert_eq!(Motor::ALL[0].opposite(), Motor::ALL[2]);
        assert_eq!(Motor::ALL[1].opposite(), Motor::ALL[3]);
        for bad in [0u8, 5, 255] {
            assert_eq!(Motor::new(bad), Err(NotAMotor(i64::from(bad))));
        }
        assert!(Motor::from_index(4).is_err());
        assert!(Motor::from_index(usize::MAX).is_err());
    }
}
