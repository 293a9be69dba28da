//! The simulation box [lo, hi] with periodic directions.
//!
//! Periodic directions use the minimum-image convention: the separation of two particles is
//! wrapped into [-L/2, L/2] along each periodic axis.

use crate::Vec3;
use serde::{Deserialize, Serialize};

/// A coordinate axis.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Axis {
    X = 0,
    Y = 1,
    Z = 2,
}

/// One of the six faces of the box.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Face {
    Xlo,
    Xhi,
    Ylo,
    Yhi,
    Zlo,
    Zhi,
}

impl Face {
    pub const ALL: [Face; 6] = [
        Face::Xlo,
        Face::Xhi,
        Face::Ylo,
        Face::Yhi,
        Face::Zlo,
        Face::Zhi,
    ];

    pub fn axis(self) -> usize {
        match self {
            Face::Xlo | Face::Xhi => 0,
            Face::Ylo | Face::Yhi => 1,
            Face::Zlo | Face::Zhi => 2,
        }
    }

    pub fn is_lo(self) -> bool {
        matches!(self, Face::Xlo | Face::Ylo | Face::Zlo)
    }

    /// Unit normal pointing into the box.
    pub fn inward_normal(self) -> Vec3 {
        let mut n = Vec3::ZERO;
        n[self.axis()] = if self.is_lo() { 1.0 } else { -1.0 };
        n
    }

    pub fn name(self) -> &'static str {
        match self {
            Face::Xlo => "xlo",
            Face::Xhi => "xhi",
            Face::Ylo => "ylo",
            Face::Yhi => "yhi",
            Face::Zlo => "zlo",
            Face::Zhi => "zhi",
        }
    }

    pub fn from_name(s: &str) -> Option<Face> {
        Face::ALL.into_iter().find(|f| f.name() == s)
    }
}

/// The box: lower and upper corners (m) and which axes are periodic.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Domain {
    /// m
    pub lo: Vec3,
    /// m
    pub hi: Vec3,
    pub periodic: [bool; 3],
}

impl Domain {
    pub fn new(lo: Vec3, hi: Vec3, periodic: [bool; 3]) -> Self {
        Domain { lo, hi, periodic }
    }

    /// Edge lengths, m.
    pub fn length(&self) -> Vec3 {
        self.hi - self.lo
    }

    pub fn volume(&self) -> f64 {
        let l = self.length();
        l.x * l.y * l.z
    }

    /// Separation a - b under the minimum-image convention on periodic axes.
    #[inline(always)]
    pub fn separation(&self, a: Vec3, b: Vec3) -> Vec3 {
        let mut d = a - b;
        let l = self.length();
        for k in 0..3 {
            if self.periodic[k] {
                let half = 0.5 * l[k];
                if d[k] > half {
                    d[k] -= l[k];
                } else if d[k] < -half {
                    d[k] += l[k];
                }
            }
        }
        d
    }

    /// Wraps a position back into the box along periodic axes.
    #[inline(always)]
    pub fn wrap(&self, mut p: Vec3) -> Vec3 {
        let l = self.length();
        for k in 0..3 {
            if self.periodic[k] {
                if p[k] < self.lo[k] {
                    p[k] += l[k];
                } else if p[k] >= self.hi[k] {
                    p[k] -= l[k];
                }
            }
        }
        p
    }

    pub fn any_periodic(&self) -> bool {
        self.periodic.iter().any(|&p| p)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn minimum_image_wraps_periodic_axes_only() {
        let d = Domain::new(Vec3::ZERO, Vec3::new(1.0, 1.0, 1.0), [true, false, true]);
        let s = d.separation(Vec3::new(0.95, 0.95, 0.05), Vec3::new(0.05, 0.05, 0.95));
        assert!((s.x - -0.1).abs() < 1e-12);
        assert!((s.y - 0.9).abs() < 1e-12);
        assert!((s.z - 0.1).abs() < 1e-12);
        assert_eq!(
            d.wrap(Vec3::new(1.2, 1.2, -0.1)),
            Vec3::new(1.2 - 1.0, 1.2, -0.1 + 1.0)
        );
    }
}
