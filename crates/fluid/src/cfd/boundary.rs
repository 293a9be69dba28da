//! Boundary conditions of the staggered-grid solver, imposed through ghost values.
//!
//! On each face of the box, for the velocity component normal to it (stored on the face)
//! and the tangential ones (stored half a cell inside):
//! - `NoSlip { velocity }`: the wall moves with `velocity` (tangentially only: a lid). The
//!   normal component on the face is the wall's (zero); the first tangential ghost is the
//!   quadratic extrapolation through the wall value and the two nearest interior values,
//!   `u_g = 8/3 u_w - 2 u_0 + 1/3 u_1`, so the wall shear is second-order accurate and a
//!   parabolic profile (plane Poiseuille flow) is represented exactly.
//! - `FreeSlip`: no normal flow, zero normal gradient of the tangential components.
//! - `Inflow { velocity }`: the whole velocity vector is prescribed on the face.
//! - `Outflow { pressure }`: the pressure on the face is prescribed (Pa); the velocity has
//!   zero normal gradient, the normal component on the face is solved for.
//! - `Periodic`: both faces of the axis; ghosts wrap around.
//!
//! For the pressure-correction Poisson equation walls, free-slip and inflow faces are
//! homogeneous Neumann, outflow faces homogeneous Dirichlet (Phi = 0 on the face).

use super::layout::Layout;
use crate::poisson::PoissonBc;

#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Boundary {
    /// wall moving tangentially with `velocity`, m/s
    NoSlip {
        velocity: [f64; 3],
    },
    FreeSlip,
    /// prescribed velocity, m/s
    Inflow {
        velocity: [f64; 3],
    },
    /// prescribed pressure, Pa
    Outflow {
        pressure: f64,
    },
    Periodic,
}

impl Boundary {
    /// The Poisson boundary condition of the pressure correction on this face.
    pub fn poisson_bc(&self) -> PoissonBc {
        match self {
            Boundary::Periodic => PoissonBc::Periodic,
            Boundary::Outflow { .. } => PoissonBc::Dirichlet,
            _ => PoissonBc::Neumann,
        }
    }

    /// True when the normal velocity on this face is fixed (not solved for).
    pub fn fixes_normal_velocity(&self) -> bool {
        !matches!(self, Boundary::Outflow { .. } | Boundary::Periodic)
    }

    /// The velocity a wall or inflow imposes on the face, m/s (zero for free slip).
    pub fn face_velocity(&self) -> [f64; 3] {
        match self {
            Boundary::NoSlip { velocity } | Boundary::Inflow { velocity } => *velocity,
            _ => [0.0; 3],
        }
    }
}

/// Periodic ghosts of one line: `g` values on each side copied from the far end.
fn wrap(v: &mut [f64], at: &impl Fn(isize) -> usize, n: isize, g: isize) {
    for m in 1..=g {
        v[at(-m)] = v[at(n - m)];
    }
    for m in 0..g {
        v[at(n + m)] = v[at(m)];
    }
}

/// Visit every line of the padded array along `axis`: `f(first index, stride)`.
fn for_each_line(lay: &Layout, axis: usize, mut f: impl FnMut(usize)) {
    let (b, c) = match axis {
        0 => (1, 2),
        1 => (0, 2),
        _ => (0, 1),
    };
    for q in 0..lay.ext[c] {
        for p in 0..lay.ext[b] {
            f(p * lay.stride[b] + q * lay.stride[c]);
        }
    }
}

/// Fill the ghosts along `axis` of velocity component `comp` for the two faces `sides`.
pub fn fill_velocity_ghosts(
    lay: &Layout,
    axis: usize,
    comp: usize,
    sides: &[Boundary; 2],
    u: &mut [f64],
) {
    let n = lay.n[axis] as isize;
    let g = lay.g[axis] as isize;
    let s = lay.stride[axis];
    let off = lay.g[axis] as isize;
    if sides[0] == Boundary::Periodic && axis > 0 {
        // the lines of `wrap` side by side: whole rows (y) or planes (z) copied at once,
        // in the same order
        let (blocks, block_stride) = if axis == 1 {
            (lay.ext[2], lay.stride[2])
        } else {
            (1, 0)
        };
        for q in 0..blocks {
            let at = |m: isize| q * block_stride + ((m + off) as usize) * s;
            for m in 1..=g {
                u.copy_within(at(n - m)..at(n - m) + s, at(-m));
            }
            for m in 0..g {
                u.copy_within(at(m)..at(m) + s, at(n + m));
            }
        }
        return;
    }
    for_each_line(lay, axis, |base| {
        // index of interior coordinate m along the line
        let at = |m: isize| base + ((m + off) as usize) * s;
        if sides[0] == Boundary::Periodic {
            // faces and cells alike: n and 0 are the same place (for faces, n is 0's copy)
            wrap(u, &at, n, g);
            return;
        }
        if comp == axis {
            // normal component: faces 0..=n
            match sides[0] {
                Boundary::Periodic => unreachable!("handled above"),
                Boundary::Outflow { .. } => {
                    for m in 1..=g {
                        u[at(-m)] = u[at(0)];
                    }
                }
                b => {
                    u[at(0)] = b.face_velocity()[axis];
                    for m in 1..=g {
                        u[at(-m)] = u[at(m.min(n))];
                    }
                }
            }
            match sides[1] {
                Boundary::Outflow { .. } => {
                    for m in 1..g {
                        u[at(n + m)] = u[at(n)];
                    }
                }
                Boundary::Periodic => unreachable!("periodic faces come in pairs"),
                b => {
                    u[at(n)] = b.face_velocity()[axis];
                    for m in 1..g {
                        u[at(n + m)] = u[at((n - m).max(0))];
                    }
                }
            }
        } else {
            // tangential component: cells 0..n
            let clamp = |m: isize| m.clamp(0, n - 1);
            match sides[0] {
                Boundary::Periodic => unreachable!("handled above"),
                Boundary::NoSlip { velocity } | Boundary::Inflow { velocity } => {
                    let w = velocity[comp];
                    u[at(-1)] = if n >= 2 {
                        8.0 / 3.0 * w - 2.0 * u[at(0)] + u[at(1)] / 3.0
                    } else {
                        2.0 * w - u[at(0)]
                    };
                    for m in 2..=g {
                        u[at(-m)] = 2.0 * w - u[at(clamp(m - 1))];
                    }
                }
                _ => {
                    for m in 1..=g {
                        u[at(-m)] = u[at(clamp(m - 1))];
                    }
                }
            }
            match sides[1] {
                Boundary::Periodic => unreachable!("periodic faces come in pairs"),
                Boundary::NoSlip { velocity } | Boundary::Inflow { velocity } => {
                    let w = velocity[comp];
                    u[at(n)] = if n >= 2 {
                        8.0 / 3.0 * w - 2.0 * u[at(n - 1)] + u[at(n - 2)] / 3.0
                    } else {
                        2.0 * w - u[at(n - 1)]
                    };
                    for m in 1..g {
                        u[at(n + m)] = 2.0 * w - u[at(clamp(n - 1 - m))];
                    }
                }
                _ => {
                    for m in 0..g {
                        u[at(n + m)] = u[at(clamp(n - 1 - m))];
                    }
                }
            }
        }
    });
}

/// Fill the ghosts along `axis` of a cell-centred scalar: the pressure (`value_on_face` gives
/// the outflow pressure) or the pressure correction (homogeneous: outflow faces hold 0).
pub fn fill_scalar_ghosts(
    lay: &Layout,
    axis: usize,
    sides: &[Boundary; 2],
    homogeneous: bool,
    p: &mut [f64],
) {
    let n = lay.n[axis] as isize;
    let g = lay.g[axis] as isize;
    let s = lay.stride[axis];
    let off = lay.g[axis] as isize;
    let clamp = |m: isize| m.clamp(0, n - 1);
    for_each_line(lay, axis, |base| {
        let at = |m: isize| base + ((m + off) as usize) * s;
        if sides[0] == Boundary::Periodic {
            wrap(p, &at, n, g);
            return;
        }
        for (side, b) in sides.iter().enumerate() {
            for m in 1..=g {
                let (ghost, mirror) = if side == 0 {
                    (at(-m), at(clamp(m - 1)))
                } else {
                    (at(n - 1 + m), at(clamp(n - m)))
                };
                p[ghost] = match b {
                    Boundary::Outflow { pressure } => {
                        let face = if homogeneous { 0.0 } else { *pressure };
                        2.0 * face - p[mirror]
                    }
                    _ => p[mirror],
                };
            }
        }
    });
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The periodic ghosts of y and z filled as whole rows and planes equal those of the
    /// line-by-line `wrap` (every entry, ghosts of the other axes included), also on an
    /// axis shorter than the ghost layers.
    #[test]
    fn periodic_ghosts_by_rows_and_planes_equal_line_by_line_ghosts() {
        for n in [[7, 5, 6], [4, 2, 9]] {
            let lay = Layout::new(n, 3);
            let field: Vec<f64> = (0..lay.len()).map(|i| (i as f64 * 0.37).sin()).collect();
            for axis in 0..3 {
                let mut fast = field.clone();
                fill_velocity_ghosts(&lay, axis, 1, &[Boundary::Periodic; 2], &mut fast);
                let mut lines = field.clone();
                let (len, g, s) = (n[axis] as isize, lay.g[axis] as isize, lay.stride[axis]);
                for_each_line(&lay, axis, |base| {
                    let at = |m: isize| base + ((m + g) as usize) * s;
                    wrap(&mut lines, &at, len, g);
                });
                assert_ne!(fast, field, "axis {axis}: nothing filled");
                assert_eq!(fast, lines, "axis {axis}, cells {n:?}");
            }
        }
    }
}
