//! Event times, found analytically or by a bracketing root search, never by time stepping.
//!
//! - Two spheres (Allen & Tildesley 1987, section 3.7; the lecture's section 1B): with
//!   r = r_j - r_i and v = v_j - v_i, contact is |r + v t| = sigma. Uniform gravity drops out
//!   of the relative motion. With radii that grow (Lubachevsky & Stillinger 1990) the contact
//!   distance is sigma(t) = sigma_0 + sigma' t, which keeps the equation quadratic:
//!   (v.v - sigma'^2) t^2 + 2 (r.v - sigma_0 sigma') t + r.r - sigma_0^2 = 0.
//!   The smaller positive root is taken in the cancellation-free form
//!   t = c / (-b + sqrt(b^2 - a c)) (Press et al., Numerical Recipes, section 5.6).
//! - A sphere and a fixed plane, or a cell face, under gravity: the gap is a quadratic in t;
//!   the first root at which the gap closes (its derivative negative) is the event.
//! - A sphere and a sinusoidally vibrating plane: the gap
//!   f(t) = c0 + c1 t + c2 t^2 - A sin(w (t0 + t) + phase) is transcendental. Its second
//!   derivative is bounded by M = 2|c2| + A w^2, so f(t + h) >= f(t) + f'(t) h - M h^2 / 2:
//!   stepping by the largest h that keeps this bound positive never passes a root
//!   (a safe bracketing march). Once f'^2 > 2 M f, the interval [t, t + 2 f / |f'|] holds
//!   exactly one root and f is monotone on it; a safeguarded Newton iteration refines it.

use granflow_core::Vec3;

/// Smallest t >= 0 at which two spheres touch, or None.
///
/// `rr` = r.r, `rv` = r.v, `vv` = v.v (r, v: separation and relative velocity, j minus i);
/// `sigma` the contact distance now, `sigma_rate` its growth rate (0 without growth).
/// Touching or overlapping spheres that approach collide at once (t = 0).
#[inline(always)]
pub fn pair_time(rr: f64, rv: f64, vv: f64, sigma: f64, sigma_rate: f64) -> Option<f64> {
    let a = vv - sigma_rate * sigma_rate;
    let b = rv - sigma * sigma_rate;
    let c = rr - sigma * sigma;
    if c <= 0.0 {
        // in contact (round-off): approaching means now; else the growth may catch up later
        if b < 0.0 {
            return Some(0.0);
        }
        if a < 0.0 {
            // overlapping by round-off and parting slower than they grow: they close again
            // when the growth catches up (no real root: they never part, nothing to do)
            let disc = b * b - a * c;
            return (disc >= 0.0).then(|| (b + disc.sqrt()) / -a);
        }
        return None;
    }
    if b >= 0.0 && a >= 0.0 {
        return None;
    }
    let disc = b * b - a * c;
    if disc < 0.0 {
        return None;
    }
    let den = -b + disc.sqrt();
    if den > 0.0 { Some(c / den) } else { None }
}

/// [`pair_time`] for spheres of fixed size, from the separation `r` and relative velocity
/// `v` (j minus i), without branches: +infinity for no collision. Every pair costs a square
/// root and a division, but the approach test (true for about half the pairs, at random)
/// no longer mispredicts; measured faster in the neighbour scans.
#[inline(always)]
pub fn pair_time_or_never(r: Vec3, v: Vec3, sigma: f64) -> f64 {
    let b = r.dot(v);
    let c = r.length_squared() - sigma * sigma;
    let disc = b * b - v.length_squared() * c;
    let t = (c / (disc.max(0.0).sqrt() - b)).max(0.0);
    if b < 0.0 && disc >= 0.0 {
        t
    } else {
        f64::INFINITY
    }
}

/// Smallest t >= 0 at which f(t) = c0 + c1 t + c2 t^2 crosses zero downwards (f' < 0), or
/// None. A gap already closed (c0 <= 0, round-off) that is closing (f' < 0, or f' = 0 and
/// f'' < 0) gives 0; one closed but opening gives the next downward crossing, if any.
#[inline(always)]
pub fn closing_root(c0: f64, c1: f64, c2: f64) -> Option<f64> {
    if c0 <= 0.0 && (c1 < 0.0 || (c1 == 0.0 && c2 < 0.0)) {
        return Some(0.0);
    }
    if c2 == 0.0 {
        return (c1 < 0.0).then(|| -c0 / c1);
    }
    let disc = c1 * c1 - 4.0 * c2 * c0;
    if disc < 0.0 {
        return None;
    }
    let s = disc.sqrt();
    // roots without cancellation: q = -(c1 + sign(c1) s) / 2, t1 = q / c2, t2 = c0 / q
    let q = -0.5 * (c1 + s.copysign(c1));
    let (r1, r2) = if q == 0.0 {
        (0.0, 0.0)
    } else {
        (q / c2, c0 / q)
    };
    let (lo, hi) = if r1 <= r2 { (r1, r2) } else { (r2, r1) };
    // f' = c1 + 2 c2 t; the downward crossing is the smaller root when c2 > 0, the larger
    // when c2 < 0
    let t = if c2 > 0.0 { lo } else { hi };
    // a double root (f' = 0) is a touch, not a crossing
    (t >= 0.0 && c1 + 2.0 * c2 * t < 0.0).then_some(t)
}

/// The gap between a sphere and a sinusoidally moving plane along its normal, seen from a
/// start time t0: f(t) = c0 + c1 t + c2 t^2 - amplitude sin(omega (t0 + t) + phase), m.
#[derive(Debug, Clone, Copy)]
pub struct VibratingGap {
    pub c0: f64,
    pub c1: f64,
    pub c2: f64,
    pub amplitude: f64,
    /// rad/s
    pub omega: f64,
    pub phase: f64,
    /// s
    pub t0: f64,
}

impl VibratingGap {
    #[inline]
    fn value_slope(&self, t: f64) -> (f64, f64) {
        let (s, c) = (self.omega * (self.t0 + t) + self.phase).sin_cos();
        (
            self.c0 + t * (self.c1 + t * self.c2) - self.amplitude * s,
            self.c1 + 2.0 * self.c2 * t - self.amplitude * self.omega * c,
        )
    }

    /// First time t in [0, horizon] at which the gap closes, or None. `tolerance` (m) is the
    /// gap counted as contact.
    pub fn first_contact(&self, horizon: f64, tolerance: f64) -> Option<f64> {
        let m = 2.0 * self.c2.abs() + self.amplitude.abs() * self.omega * self.omega;
        let mut t = 0.0;
        for _ in 0..100_000 {
            let (f, fp) = self.value_slope(t);
            if f <= tolerance {
                if fp < 0.0 {
                    return Some(t);
                }
                // touching but separating: march on by the slope alone
                let h = if m > 0.0 {
                    2.0 * fp.max(0.0) / m
                } else {
                    f64::INFINITY
                };
                t += h.max(1e-12 * (1.0 + t));
            } else if fp < 0.0 && fp * fp > 2.0 * m * f {
                // one root in [t, t + 2 f / |f'|], f monotone there: refine
                return self
                    .refine(t, t + 2.0 * f / -fp, tolerance)
                    .filter(|&r| r <= horizon);
            } else {
                // largest step keeping f(t) + f' h - M h^2/2 > 0
                let h = (fp + (fp * fp + 2.0 * m * f).sqrt()) / m;
                t += h;
            }
            if t > horizon {
                return None;
            }
        }
        None
    }

    /// Newton's method kept inside [a, b] (f(a) > 0 > f(b), f monotone), with bisection
    /// when a step leaves the bracket, until |f| is a thousandth of the contact tolerance or
    /// the bracket is a few ulps wide (then its left end: touching, not overlapping).
    fn refine(&self, mut a: f64, mut b: f64, tolerance: f64) -> Option<f64> {
        let mut t = a;
        for _ in 0..100 {
            let (f, fp) = self.value_slope(t);
            if f > 0.0 {
                a = t;
            } else {
                b = t;
            }
            if f.abs() <= tolerance * 1e-3 {
                return Some(t);
            }
            if b - a <= 4.0 * f64::EPSILON * b.abs() {
                return Some(a);
            }
            let newton = t - f / fp;
            t = if fp < 0.0 && newton > a && newton < b {
                newton
            } else {
                0.5 * (a + b)
            };
        }
        Some(a)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn head_on_pair_meets_when_the_gap_closes() {
        // centres 3 apart, closing at 2: contact at distance 1 after t = 1
        let t = pair_time(9.0, -6.0, 4.0, 1.0, 0.0).unwrap();
        assert!((t - 1.0).abs() < 1e-15, "{t}");
        // moving apart: never
        assert_eq!(pair_time(9.0, 6.0, 4.0, 1.0, 0.0), None);
        // a miss: r = (3, 2, 0), v = (-1, 0, 0), impact parameter 2 > sigma 1
        assert_eq!(pair_time(13.0, -3.0, 1.0, 1.0, 0.0), None);
    }

    #[test]
    fn oblique_pair_matches_geometry() {
        // r = (4, 0.6, 0), v = (-1, 0, 0), sigma = 1: x(t) = 4 - t, contact when
        // (4 - t)^2 + 0.36 = 1, t = 4 - 0.8
        let t = pair_time(16.36, -4.0, 1.0, 1.0, 0.0).unwrap();
        assert!((t - 3.2).abs() < 1e-14, "{t}");
    }

    #[test]
    fn fixed_size_shortcut_agrees_with_the_general_root() {
        let mut x: u64 = 99;
        let mut rnd = || {
            x = x
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (x >> 11) as f64 / (1u64 << 53) as f64 * 4.0 - 2.0
        };
        for _ in 0..10_000 {
            let r = Vec3::new(rnd(), rnd(), rnd());
            let v = Vec3::new(rnd(), rnd(), rnd());
            let a = pair_time(r.length_squared(), r.dot(v), v.length_squared(), 1.0, 0.0);
            let never = pair_time_or_never(r, v, 1.0);
            let b = (never < f64::INFINITY).then_some(never);
            match (a, b) {
                (Some(a), Some(b)) => assert!((a - b).abs() <= 1e-15 * (1.0 + a), "{a} {b}"),
                (None, None) => {}
                // touching and separating: the general form may schedule nothing either way
                other => panic!("{r} {v}: {other:?}"),
            }
        }
    }

    #[test]
    fn growing_spheres_meet_even_at_rest() {
        // at rest 2 apart, sigma = 1 growing at 0.5 per unit time: contact at t = 2
        let t = pair_time(4.0, 0.0, 0.0, 1.0, 0.5).unwrap();
        assert!((t - 2.0).abs() < 1e-14, "{t}");
        // overlapping by round-off, parting, but the growth never lets them part (no real
        // root): no event, and no NaN time
        assert_eq!(pair_time(0.81, 1.05, 0.25, 1.0, 1.0), None);
    }

    #[test]
    fn falling_sphere_reaches_the_floor() {
        // gap 1 m, at rest, g = 9.81: t = sqrt(2 / 9.81)
        let t = closing_root(1.0, 0.0, -0.5 * 9.81).unwrap();
        assert!((t - (2.0 / 9.81f64).sqrt()).abs() < 1e-15);
        // thrown up at 2 m/s from gap 0: back after 2 v / g, not at t = 0
        let t = closing_root(0.0, 2.0, -0.5 * 9.81).unwrap();
        assert!((t - 4.0 / 9.81).abs() < 1e-15, "{t}");
        // thrown up from just below (round-off): still the return, not an immediate hit
        let t = closing_root(-1e-18, 2.0, -0.5 * 9.81).unwrap();
        assert!((t - 4.0 / 9.81).abs() < 1e-12, "{t}");
        // rising in gravity towards a ceiling 0.1 m above at 2 m/s: first root
        let t = closing_root(0.1, -2.0, 0.5 * 9.81).unwrap();
        let exact = (2.0 - (4.0f64 - 2.0 * 9.81 * 0.1).sqrt()) / 9.81;
        assert!((t - exact).abs() < 1e-15, "{t} {exact}");
        // too slow to reach the ceiling
        assert_eq!(closing_root(1.0, -2.0, 0.5 * 9.81), None);
        // at rest on a face (round-off either side) and accelerating out: now
        assert_eq!(closing_root(-1e-18, 0.0, -4.9), Some(0.0));
        assert_eq!(closing_root(0.0, 0.0, -4.9), Some(0.0));
        // at rest on a face and accelerating in: never
        assert_eq!(closing_root(-1e-18, 0.0, 4.9), None);
        // no motion at all along the normal: never (no ping-pong between two cells)
        assert_eq!(closing_root(0.0, 0.0, 0.0), None);
    }

    /// Dense sampling finds the first sign change of the gap; the march must agree.
    #[test]
    fn vibrating_plate_first_contact_is_the_first_root() {
        let omega = 2.0 * std::f64::consts::PI * 50.0;
        let mut worst: f64 = 0.0;
        for k in 0..200 {
            let s = k as f64 * 0.137;
            let gap = VibratingGap {
                c0: 1e-3 * (0.2 + (s * 1.3).sin().abs()),
                c1: 0.05 * (s * 0.7).cos(),
                c2: -0.5 * 9.81,
                amplitude: 1e-3 * (0.5 + 0.5 * (s * 0.31).sin().abs()),
                omega,
                phase: s,
                t0: 0.01 * s,
            };
            if gap.value_slope(0.0).0 <= 0.0 {
                continue; // starts inside the plate: not a first-contact question
            }
            let horizon = 0.2;
            let found = gap.first_contact(horizon, 1e-14);
            // reference: sampling at 1e-7 s, then bisection
            let n = (horizon / 1e-7) as usize;
            let mut reference = None;
            let mut prev = gap.value_slope(0.0).0;
            for i in 1..=n {
                let t = i as f64 * 1e-7;
                let f = gap.value_slope(t).0;
                if prev > 0.0 && f <= 0.0 {
                    let (mut a, mut b) = (t - 1e-7, t);
                    for _ in 0..60 {
                        let m = 0.5 * (a + b);
                        if gap.value_slope(m).0 > 0.0 {
                            a = m
                        } else {
                            b = m
                        }
                    }
                    reference = Some(a);
                    break;
                }
                prev = f;
            }
            match (found, reference) {
                (Some(a), Some(b)) => worst = worst.max((a - b).abs()),
                (None, None) => {}
                other => panic!("case {k}: march {:?} vs sampling {:?}", other.0, other.1),
            }
        }
        // agreement to 1e-12 s: far below any physical time scale here (period 0.02 s)
        assert!(worst < 1e-12, "worst disagreement {worst:e} s");
    }
}
