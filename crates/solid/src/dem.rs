//! The soft-sphere DEM stepper: velocity Verlet with rotation (the kick-drift-kick form of the
//! lecture's position Verlet R(t+dt) = 2R(t) - R(t-dt) + F/M dt^2, which it equals for the
//! positions), forces from contacts, long-range pairs, walls and gravity.
//!
//! One step: v += F/m dt/2, w += T/I dt/2, x += v dt; rebuild the Verlet list when needed;
//! forces at the new positions and half-step velocities (as LAMMPS fix nve/sphere);
//! v += F/m dt/2, w += T/I dt/2.
//!
//! Parallel and deterministic: the pair loop runs over as many contiguous row blocks as there
//! are rayon threads, each accumulating into its own buffer; buffers are summed per particle in
//! block order. Other reductions use fixed chunks. Same input and thread count, same bits.

use crate::contact::{ContactKinematics, ContactModel, NormalLaw, contact_force};
use crate::long_range::LongRange;
use crate::neighbour::NeighbourList;
use crate::particles::Particles;
use crate::walls::PlaneWall;
use granflow_core::{Domain, Error, Result, Vec3};
use rayon::prelude::*;

/// Particles per task in the per-particle passes; fixed so that sums do not depend on threads.
pub const PASS_CHUNK: usize = 4096;

/// What stays fixed during a run.
#[derive(Debug, Clone, PartialEq)]
pub struct DemSettings {
    /// s
    pub dt: f64,
    /// m/s^2
    pub gravity: Vec3,
    pub domain: Domain,
    pub contact: ContactModel,
    /// particle-particle Coulomb friction coefficient
    pub friction: f64,
    pub long_range: LongRange,
    /// Verlet skin, m
    pub skin: f64,
    /// largest overlap allowed, as a fraction of the smaller radius of the contact
    pub max_overlap: f64,
}

/// Counters from the last force evaluation.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ContactStats {
    /// particle-particle contacts now
    pub contacts: usize,
    /// particle-wall contacts now
    pub wall_contacts: usize,
    /// particle-particle contacts begun since the start (collisions)
    pub collisions: u64,
    /// largest overlap / smaller radius
    pub max_overlap_ratio: f64,
}

#[derive(Debug, Clone, Default)]
struct BlockBuffer {
    lo: usize,
    force: Vec<Vec3>,
    torque: Vec<Vec3>,
}

/// The whole particle system and its stepper.
#[derive(Debug, Clone)]
pub struct Dem {
    pub settings: DemSettings,
    pub particles: Particles,
    pub walls: Vec<PlaneWall>,
    /// tangential spring of each particle against each wall, index i * max(walls, 1) + w, m
    pub wall_shear: Vec<Vec3>,
    pub wall_touching: Vec<bool>,
    pub list: NeighbourList,
    /// s
    pub time: f64,
    pub steps: u64,
    pub stats: ContactStats,
    /// force the particles exert on each wall at the last evaluation, N
    pub wall_force: Vec<Vec3>,
    blocks: Vec<BlockBuffer>,
}

impl Dem {
    pub fn new(settings: DemSettings, particles: Particles, walls: Vec<PlaneWall>) -> Self {
        let slots = walls.len().max(1);
        let n = particles.len();
        Dem {
            list: NeighbourList::new(settings.skin),
            settings,
            wall_shear: vec![Vec3::ZERO; n * slots],
            wall_touching: vec![false; n * slots],
            wall_force: vec![Vec3::ZERO; walls.len()],
            particles,
            walls,
            time: 0.0,
            steps: 0,
            stats: ContactStats::default(),
            blocks: Vec::new(),
        }
    }

    /// Adds particles (pouring); their wall history starts empty. The list is rebuilt next step.
    pub fn append(&mut self, more: &Particles) {
        let p = &mut self.particles;
        p.id.extend_from_slice(&more.id);
        p.position.extend_from_slice(&more.position);
        p.velocity.extend_from_slice(&more.velocity);
        p.omega.extend_from_slice(&more.omega);
        p.force.extend_from_slice(&more.force);
        p.torque.extend_from_slice(&more.torque);
        p.radius.extend_from_slice(&more.radius);
        p.mass.extend_from_slice(&more.mass);
        p.inertia.extend_from_slice(&more.inertia);
        p.charge.extend_from_slice(&more.charge);
        p.species.extend_from_slice(&more.species);
        let slots = self.walls.len().max(1);
        self.wall_shear.resize(p.len() * slots, Vec3::ZERO);
        self.wall_touching.resize(p.len() * slots, false);
        // keep the old rows, give the new particles empty rows; rebuilt before the next forces
        let last = *self.list.offsets.last().unwrap_or(&0);
        if self.list.offsets.is_empty() {
            self.list.offsets.push(0);
        }
        self.list.offsets.resize(p.len() + 1, last);
        self.list.reference.clear();
    }

    /// Forces at the current state; call once before the first step (and after appending).
    pub fn initialize(&mut self) -> Result<()> {
        self.check_state()?;
        self.rebuild_list();
        self.compute_forces()
    }

    fn rebuild_list(&mut self) {
        let p = &self.particles;
        self.list.build(
            &self.settings.domain,
            &p.position,
            &p.radius,
            &p.charge,
            &self.settings.long_range,
        );
    }

    /// One velocity-Verlet step of dt.
    pub fn step(&mut self) -> Result<()> {
        let dt = self.settings.dt;
        let half = 0.5 * dt;
        let domain = self.settings.domain;
        {
            let p = &mut self.particles;
            (
                p.position.par_iter_mut(),
                p.velocity.par_iter_mut(),
                p.omega.par_iter_mut(),
                p.force.par_iter(),
                p.torque.par_iter(),
                p.mass.par_iter(),
                p.inertia.par_iter(),
            )
                .into_par_iter()
                .with_min_len(PASS_CHUNK)
                .for_each(|(x, v, w, f, t, m, inertia)| {
                    *v += (half / m) * *f;
                    *w += (half / inertia) * *t;
                    *x = domain.wrap(*x + dt * *v);
                });
        }
        self.time = (self.steps + 1) as f64 * dt;
        self.steps += 1;
        self.check_state()?;
        if self.list.needs_rebuild(&domain, &self.particles.position) {
            self.rebuild_list();
        }
        self.compute_forces()?;
        let p = &mut self.particles;
        (
            p.velocity.par_iter_mut(),
            p.omega.par_iter_mut(),
            p.force.par_iter(),
            p.torque.par_iter(),
            p.mass.par_iter(),
            p.inertia.par_iter(),
        )
            .into_par_iter()
            .with_min_len(PASS_CHUNK)
            .for_each(|(v, w, f, t, m, inertia)| {
                *v += (half / m) * *f;
                *w += (half / inertia) * *t;
            });
        Ok(())
    }

    /// Stops on NaN and on particles outside the box (beyond the walls' reach).
    fn check_state(&self) -> Result<()> {
        let domain = self.settings.domain;
        let p = &self.particles;
        let margin = self
            .walls
            .iter()
            .map(|w| w.motion.max_excursion())
            .fold(0.0, f64::max)
            + p.max_radius();
        let bad = p
            .position
            .par_iter()
            .zip(p.velocity.par_iter())
            .with_min_len(PASS_CHUNK)
            .position_first(|(x, v)| {
                if !(x.is_finite() && v.is_finite()) {
                    return true;
                }
                (0..3).any(|k| {
                    !domain.periodic[k]
                        && (x[k] < domain.lo[k] - margin || x[k] > domain.hi[k] + margin)
                })
            });
        if let Some(i) = bad {
            let x = p.position[i];
            let v = p.velocity[i];
            let what = if x.is_finite() && v.is_finite() {
                "particle left the domain"
            } else {
                "non-finite position or velocity (NaN)"
            };
            return Err(Error::unstable(
                what,
                format!(
                    "particle id {} at ({:.6e}, {:.6e}, {:.6e}) m with velocity ({:.3e}, {:.3e}, {:.3e}) m/s, step {}, t = {:.6e} s; domain [{:?}, {:?}]",
                    p.id[i],
                    x.x,
                    x.y,
                    x.z,
                    v.x,
                    v.y,
                    v.z,
                    self.steps,
                    self.time,
                    domain.lo.to_array(),
                    domain.hi.to_array()
                ),
            ));
        }
        Ok(())
    }

    fn compute_forces(&mut self) -> Result<()> {
        match self.settings.contact {
            ContactModel::Linear(law) => self.compute_forces_with(law),
            ContactModel::Hertz(law) => self.compute_forces_with(law),
        }
    }

    fn compute_forces_with<L: NormalLaw>(&mut self, law: L) -> Result<()> {
        let n = self.particles.len();
        let threads = rayon::current_num_threads().max(1);
        let blocks = threads.min(n.max(1));
        // Row blocks with balanced numbers of entries.
        let entries = self.list.len();
        let mut bounds = Vec::with_capacity(blocks + 1);
        bounds.push(0usize);
        for b in 1..blocks {
            let target = (entries * b / blocks) as u32;
            let i = self.list.offsets.partition_point(|&o| o < target).min(n);
            bounds.push(i.max(*bounds.last().unwrap()));
        }
        bounds.push(n);
        self.blocks.resize_with(blocks, BlockBuffer::default);

        let settings = &self.settings;
        let domain = settings.domain;
        let dt = settings.dt;
        let friction = settings.friction;
        let long_range = settings.long_range;
        let long_active = long_range.is_active();
        let p = &self.particles;
        let offsets = &self.list.offsets;
        let neighbours = &self.list.neighbours;
        let mut shear_touch = split_blocks(
            offsets,
            &bounds,
            &mut self.list.shear,
            &mut self.list.touching,
        );

        let results: Vec<ContactStats> = self
            .blocks
            .par_iter_mut()
            .zip(shear_touch.par_iter_mut())
            .enumerate()
            .map(|(b, (buf, (shear, touching)))| {
                let lo = bounds[b];
                let hi = bounds[b + 1];
                let base = offsets[lo] as usize;
                let mut top = hi;
                for i in lo..hi {
                    let r = offsets[i] as usize..offsets[i + 1] as usize;
                    if !r.is_empty() {
                        top = top.max(neighbours[r.end - 1] as usize + 1);
                    }
                }
                buf.lo = lo;
                buf.force.clear();
                buf.force.resize(top - lo, Vec3::ZERO);
                buf.torque.clear();
                buf.torque.resize(top - lo, Vec3::ZERO);
                let mut stats = ContactStats::default();
                for i in lo..hi {
                    let xi = p.position[i];
                    let vi = p.velocity[i];
                    let wi = p.omega[i];
                    let ri = p.radius[i];
                    let mi = p.mass[i];
                    let mut fi = Vec3::ZERO;
                    let mut ti = Vec3::ZERO;
                    for e in offsets[i] as usize..offsets[i + 1] as usize {
                        let j = neighbours[e] as usize;
                        let k = e - base;
                        let d = domain.separation(xi, p.position[j]);
                        let r2 = d.length_squared();
                        let rj = p.radius[j];
                        let rsum = ri + rj;
                        let mut f = Vec3::ZERO;
                        let in_contact = r2 < rsum * rsum;
                        if in_contact {
                            let r = r2.sqrt();
                            let normal = d / r;
                            let overlap = rsum - r;
                            let arm_i = ri - 0.5 * overlap;
                            let arm_j = rj - 0.5 * overlap;
                            let mj = p.mass[j];
                            let kin = ContactKinematics {
                                normal,
                                overlap,
                                relative_velocity: vi
                                    - p.velocity[j]
                                    - (arm_i * wi + arm_j * p.omega[j]).cross(normal),
                                m_eff: mi * mj / (mi + mj),
                                r_eff: ri * rj / rsum,
                            };
                            let (fc, ft) = contact_force(&law, friction, &kin, &mut shear[k], dt);
                            f = fc;
                            let tn = normal.cross(ft);
                            ti -= arm_i * tn;
                            buf.torque[j - lo] -= arm_j * tn;
                            if !touching[k] {
                                touching[k] = true;
                                stats.collisions += 1;
                            }
                            stats.contacts += 1;
                            stats.max_overlap_ratio =
                                stats.max_overlap_ratio.max(overlap / ri.min(rj));
                        } else if touching[k] {
                            touching[k] = false;
                            shear[k] = Vec3::ZERO;
                        }
                        if long_active {
                            let r = r2.sqrt();
                            if let Some(c) = long_range.coulomb {
                                f += c.force(p.charge[i], p.charge[j], d, r);
                            }
                            if let Some(v) = long_range.van_der_waals {
                                let mag = v.magnitude(r - rsum, ri * rj / rsum);
                                f -= (mag / r) * d;
                            }
                        }
                        fi += f;
                        buf.force[j - lo] -= f;
                    }
                    buf.force[i - lo] += fi;
                    buf.torque[i - lo] += ti;
                }
                stats
            })
            .collect();
        drop(shear_touch);

        let mut stats = ContactStats {
            collisions: self.stats.collisions,
            ..Default::default()
        };
        for s in &results {
            stats.contacts += s.contacts;
            stats.collisions += s.collisions;
            stats.max_overlap_ratio = stats.max_overlap_ratio.max(s.max_overlap_ratio);
        }

        // Sum the block buffers in block order, add gravity and walls.
        let blocks = &self.blocks;
        let gravity = settings.gravity;
        let walls = &self.walls;
        let nw = walls.len();
        let slots = nw.max(1);
        let t = self.time;
        let wall_state: Vec<(Vec3, Vec3)> = walls
            .iter()
            .map(|w| (w.point_at(t), w.motion.velocity(t)))
            .collect();
        let wall_friction: Vec<f64> = walls.iter().map(|w| w.friction).collect();
        let vdw = long_range.van_der_waals;
        let p = &mut self.particles;
        let chunk_results: Vec<(Vec<Vec3>, usize, f64)> = (
            p.force.par_chunks_mut(PASS_CHUNK),
            p.torque.par_chunks_mut(PASS_CHUNK),
            self.wall_shear.par_chunks_mut(PASS_CHUNK * slots),
            self.wall_touching.par_chunks_mut(PASS_CHUNK * slots),
        )
            .into_par_iter()
            .enumerate()
            .map(|(c, (force, torque, wshear, wtouch))| {
                let mut reaction = vec![Vec3::ZERO; nw];
                let mut wall_contacts = 0usize;
                let mut max_ratio: f64 = 0.0;
                for (o, (fo, to)) in force.iter_mut().zip(torque.iter_mut()).enumerate() {
                    let i = c * PASS_CHUNK + o;
                    let mut f = p.mass[i] * gravity;
                    let mut tq = Vec3::ZERO;
                    for b in blocks {
                        if i >= b.lo && i < b.lo + b.force.len() {
                            f += b.force[i - b.lo];
                            tq += b.torque[i - b.lo];
                        }
                    }
                    let x = p.position[i];
                    let radius = p.radius[i];
                    for (w, wall) in walls.iter().enumerate() {
                        let (point, wall_velocity) = wall_state[w];
                        let dist = (x - point).dot(wall.normal);
                        let slot = o * slots + w;
                        let mut fw = Vec3::ZERO;
                        if dist < radius {
                            let overlap = radius - dist;
                            let arm = radius - 0.5 * overlap;
                            let normal = wall.normal;
                            let kin = ContactKinematics {
                                normal,
                                overlap,
                                relative_velocity: p.velocity[i]
                                    - wall_velocity
                                    - (arm * p.omega[i]).cross(normal),
                                m_eff: p.mass[i],
                                r_eff: radius,
                            };
                            let (fc, ft) =
                                contact_force(&law, wall_friction[w], &kin, &mut wshear[slot], dt);
                            fw = fc;
                            tq -= arm * normal.cross(ft);
                            wtouch[slot] = true;
                            wall_contacts += 1;
                            max_ratio = max_ratio.max(overlap / radius);
                        } else if wtouch[slot] {
                            wtouch[slot] = false;
                            wshear[slot] = Vec3::ZERO;
                        }
                        if let Some(v) = vdw {
                            fw -= v.magnitude(dist - radius, radius) * wall.normal;
                        }
                        f += fw;
                        reaction[w] -= fw;
                    }
                    *fo = f;
                    *to = tq;
                }
                (reaction, wall_contacts, max_ratio)
            })
            .collect();
        self.wall_force.iter_mut().for_each(|f| *f = Vec3::ZERO);
        for (reaction, wc, ratio) in chunk_results {
            for (acc, r) in self.wall_force.iter_mut().zip(reaction) {
                *acc += r;
            }
            stats.wall_contacts += wc;
            stats.max_overlap_ratio = stats.max_overlap_ratio.max(ratio);
        }
        self.stats = stats;
        if stats.max_overlap_ratio > settings.max_overlap {
            return Err(self.overlap_error());
        }
        Ok(())
    }

    fn overlap_error(&self) -> Error {
        Error::unstable(
            "contact overlap limit",
            format!(
                "an overlap reached {:.3} of the smaller radius (limit run.max_overlap = {}) at step {}, t = {:.6e} s: \
                 the time step is too large or the stiffness too low for these impact speeds",
                self.stats.max_overlap_ratio, self.settings.max_overlap, self.steps, self.time
            ),
        )
    }
}

/// Per-block mutable pieces of the entry arrays.
fn split_blocks<'a>(
    offsets: &[u32],
    bounds: &[usize],
    shear: &'a mut [Vec3],
    touching: &'a mut [bool],
) -> Vec<(&'a mut [Vec3], &'a mut [bool])> {
    let mut out = Vec::with_capacity(bounds.len() - 1);
    let mut a = shear;
    let mut b = touching;
    for w in bounds.windows(2) {
        let len = (offsets[w[1]] - offsets[w[0]]) as usize;
        let (ha, ta) = std::mem::take(&mut a).split_at_mut(len);
        let (hb, tb) = std::mem::take(&mut b).split_at_mut(len);
        out.push((ha, hb));
        a = ta;
        b = tb;
    }
    out
}
