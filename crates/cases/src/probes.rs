//! Probes: measurements taken during a run that end up as named figures in summary.json.
//!
//! - collision: restitution e = -v_n(after)/v_n(before) and contact duration of the first
//!   collision of particle id 1 (with id 2, or with the nearest wall when it is alone); the
//!   start and end of contact are the zero crossings of the overlap, linearly interpolated
//!   between steps (as ../shared/peers/dem/collide_analyze.py does for LAMMPS).
//! - takeoff: the first lift-off of particle id 1 from the floor (wall "zlo"), as a phase of the
//!   floor's vibration, for comparison with arcsin(1/Gamma) (a ball on a plate leaves it when
//!   the plate's downward acceleration exceeds g).
//! - solid fraction of a horizontal slab, with the exact volume of each sphere inside it.

use granflow_core::Vec3;
use granflow_solid::{Dem, WallMotion};
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct CollisionProbe {
    prev_overlap: Option<f64>,
    prev_time: f64,
    prev_vn: f64,
    start: Option<f64>,
    vn_in: f64,
    pub end: Option<f64>,
    pub restitution: Option<f64>,
    pub contact_time: Option<f64>,
    pub max_overlap: f64,
}

/// Overlap (m) and normal relative velocity (m/s) of particle slot 0 with its partner.
fn pair_state(dem: &Dem) -> Option<(f64, f64)> {
    let p = &dem.particles;
    if p.is_empty() {
        return None;
    }
    if p.len() >= 2 {
        let d = dem.settings.domain.separation(p.position[0], p.position[1]);
        let r = d.length();
        let n = d / r;
        return Some((
            p.radius[0] + p.radius[1] - r,
            (p.velocity[0] - p.velocity[1]).dot(n),
        ));
    }
    // alone: the nearest wall
    dem.walls
        .iter()
        .map(|w| {
            let dist = (p.position[0] - w.point_at(dem.time)).dot(w.normal);
            let vn = (p.velocity[0] - w.motion.velocity(dem.time)).dot(w.normal);
            (p.radius[0] - dist, vn)
        })
        .max_by(|a, b| a.0.total_cmp(&b.0))
}

impl CollisionProbe {
    pub fn observe(&mut self, dem: &Dem) {
        if self.end.is_some() {
            return;
        }
        let Some((h, vn)) = pair_state(dem) else {
            return;
        };
        let t = dem.time;
        if let Some(h0) = self.prev_overlap {
            if self.start.is_none() && h0 <= 0.0 && h > 0.0 {
                self.start = Some(self.prev_time + (t - self.prev_time) * (-h0) / (h - h0));
                self.vn_in = self.prev_vn;
            } else if let Some(t0) = self.start
                && h0 > 0.0
                && h <= 0.0
            {
                let t1 = self.prev_time + (t - self.prev_time) * h0 / (h0 - h);
                self.end = Some(t1);
                self.contact_time = Some(t1 - t0);
                self.restitution = Some(-vn / self.vn_in);
            }
        }
        if self.start.is_some() {
            self.max_overlap = self.max_overlap.max(h);
        }
        self.prev_overlap = Some(h);
        self.prev_time = t;
        self.prev_vn = vn;
    }
}

#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct TakeoffProbe {
    prev_overlap: Option<f64>,
    prev_time: f64,
    /// time of the first lift-off, s
    pub first_takeoff: Option<f64>,
    /// phase of the floor vibration at the first lift-off, rad in [0, 2 pi)
    pub first_phase: Option<f64>,
    pub takeoffs: u64,
    /// largest gap between the sphere and the floor, m
    pub max_gap: f64,
}

impl TakeoffProbe {
    pub fn observe(&mut self, dem: &Dem) {
        let p = &dem.particles;
        let Some(floor) = dem.walls.iter().find(|w| w.name == "zlo") else {
            return;
        };
        if p.is_empty() {
            return;
        }
        let t = dem.time;
        let h = p.radius[0] - (p.position[0] - floor.point_at(t)).dot(floor.normal);
        self.max_gap = self.max_gap.max(-h);
        if let Some(h0) = self.prev_overlap
            && h0 > 0.0
            && h <= 0.0
        {
            self.takeoffs += 1;
            if self.first_takeoff.is_none() {
                let t1 = self.prev_time + (t - self.prev_time) * h0 / (h0 - h);
                self.first_takeoff = Some(t1);
                if let WallMotion::Sinusoidal {
                    frequency, phase, ..
                } = floor.motion
                {
                    self.first_phase =
                        Some((2.0 * PI * frequency * t1 + phase).rem_euclid(2.0 * PI));
                }
            }
        }
        self.prev_overlap = Some(h);
        self.prev_time = t;
    }
}

/// Volume of a sphere of radius r centred at height zc that lies between z = a and z = b, m^3.
pub fn sphere_slab_volume(zc: f64, r: f64, a: f64, b: f64) -> f64 {
    // volume of the part below height z: cap formula V(h) = pi h^2 (3r - h)/3, h = z - (zc - r)
    let below = |z: f64| {
        let h = (z - (zc - r)).clamp(0.0, 2.0 * r);
        PI * h * h * (3.0 * r - h) / 3.0
    };
    below(b) - below(a)
}

/// Solid fraction of the slab z in [a, b] across the whole box cross-section.
pub fn slab_solid_fraction(dem: &Dem, a: f64, b: f64) -> f64 {
    let d = &dem.settings.domain;
    let l = d.length();
    let area = l.x * l.y;
    let p = &dem.particles;
    let vol: f64 = (0..p.len())
        .map(|i| sphere_slab_volume(p.position[i].z, p.radius[i], a, b))
        .sum();
    vol / (area * (b - a))
}

/// Height of the highest particle top, m.
pub fn bed_top(dem: &Dem) -> f64 {
    let p = &dem.particles;
    (0..p.len())
        .map(|i| p.position[i].z + p.radius[i])
        .fold(f64::NEG_INFINITY, f64::max)
}

/// Weight of all particles along gravity, N.
pub fn weight(dem: &Dem) -> Vec3 {
    dem.particles.total_mass() * dem.settings.gravity
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn slab_volume_of_whole_and_half_sphere() {
        let r = 0.5;
        let full = 4.0 / 3.0 * PI * r * r * r;
        assert!((sphere_slab_volume(0.0, r, -1.0, 1.0) - full).abs() < 1e-15);
        assert!((sphere_slab_volume(0.0, r, 0.0, 1.0) - 0.5 * full).abs() < 1e-15);
        assert_eq!(sphere_slab_volume(0.0, r, 2.0, 3.0), 0.0);
    }
}
