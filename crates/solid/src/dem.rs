//! The soft-sphere DEM stepper: velocity Verlet with rotation (the kick-drift-kick form of the
//! lecture's position Verlet R(t+dt) = 2R(t) - R(t-dt) + F/M dt^2, which it equals for the
//! positions), forces from contacts, long-range pairs, walls and gravity.
//!
//! One step: v += F/m dt/2, w += T/I dt/2, x += v dt; rebuild the Verlet list when needed;
//! forces at the new positions and half-step velocities (as LAMMPS fix nve/sphere);
//! v += F/m dt/2, w += T/I dt/2.
//!
//! Parallel and deterministic: the pair loop runs over as many contiguous row blocks as there
//! are rayon threads, the first accumulating into the particles' forces (set to the body
//! forces after the opening kick), each other one into its own buffer; buffers are summed per
//! particle in block order. The contacts themselves are computed four at a time
//! ([`crate::lanes`]). Other reductions use fixed chunks. Same input and thread count, same
//! bits.

use crate::contact::{ContactKinematics, ContactModel, NormalLaw, contact_force};
use crate::lanes::{self, PairBlock, PairScratch, PairState};
use crate::long_range::LongRange;
use crate::neighbour::NeighbourList;
use crate::particles::Particles;
use crate::walls::{PlaneWall, WallMotion};
use granflow_core::{Domain, Error, Result, Vec3};
use rayon::prelude::*;
use std::time::Instant;

/// Particles per task in the reductions over particles (energies, momenta); fixed so that
/// sums do not depend on threads.
pub const PASS_CHUNK: usize = 4096;

/// Particles per task in the two integration passes of a step: two tasks per thread. These
/// passes sum nothing across particles (each particle's update is its own, the checks are
/// an and and a maximum), so the split may follow the thread count without changing a bit.
fn step_chunk(n: usize) -> usize {
    let threads = rayon::current_num_threads().max(1);
    n.div_ceil(2 * threads).next_multiple_of(64).max(512)
}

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
    /// the motion of the whole container (a vibrated box): the particles are followed in
    /// the container's frame, where its walls stand still and every particle feels the
    /// inertial acceleration -a(t) besides gravity ([`DemSettings::gravity_at`])
    pub frame: WallMotion,
}

impl DemSettings {
    /// The body acceleration in the container's frame at time t: gravity minus the frame's
    /// acceleration, m/s^2 (just gravity for a container at rest).
    #[inline]
    pub fn gravity_at(&self, t: f64) -> Vec3 {
        self.gravity - self.frame.acceleration(t)
    }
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

/// Wall time spent in each phase of the step, s (rapier-style counters, always on).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct StepTimers {
    /// half-kick, drift and the state checks
    pub integrate: f64,
    /// Verlet list and wall candidate rebuilds
    pub neighbours: f64,
    /// particle pairs
    pub pairs: f64,
    /// particle-wall contacts
    pub walls: f64,
    /// summing pair buffers, gravity and walls per particle, with the closing half-kick
    pub reduce: f64,
}

#[derive(Debug, Clone, Default)]
struct BlockBuffer {
    lo: usize,
    force: Vec<Vec3>,
    torque: Vec<Vec3>,
    /// what pass 1 of the pair loop hands pass 2
    scratch: PairScratch,
}

/// The particles that may touch one wall before the next list rebuild, with their contact
/// history (sorted by particle slot).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct WallContacts {
    pub candidates: Vec<u32>,
    /// tangential spring, m
    pub shear: Vec<Vec3>,
    pub touching: Vec<bool>,
    /// force and torque on each candidate at the last evaluation (scratch), N and N m
    pub force: Vec<Vec3>,
    pub torque: Vec<Vec3>,
}

/// The whole particle system and its stepper.
#[derive(Debug, Clone)]
pub struct Dem {
    pub settings: DemSettings,
    pub particles: Particles,
    pub walls: Vec<PlaneWall>,
    /// per wall: candidates and their contact history
    pub wall_contacts: Vec<WallContacts>,
    pub list: NeighbourList,
    /// s
    pub time: f64,
    pub steps: u64,
    pub stats: ContactStats,
    pub timers: StepTimers,
    /// force the particles exert on each wall at the last evaluation, N
    pub wall_force: Vec<Vec3>,
    /// a force added to each particle at every evaluation (the fluid's drag and pressure
    /// force in CFD-DEM, held over the sub-steps of one gas step), N; empty for none,
    /// else one entry per particle
    pub external_force: Vec<Vec3>,
    /// how far outside the box a particle may be before it counts as escaped, m
    /// (the largest wall excursion plus the largest radius; see [`Dem::particles_changed`])
    escape_margin: f64,
    blocks: Vec<BlockBuffer>,
}

impl Dem {
    pub fn new(settings: DemSettings, particles: Particles, walls: Vec<PlaneWall>) -> Self {
        let mut dem = Dem {
            list: NeighbourList::new(settings.skin),
            settings,
            wall_contacts: vec![WallContacts::default(); walls.len()],
            wall_force: vec![Vec3::ZERO; walls.len()],
            particles,
            walls,
            time: 0.0,
            steps: 0,
            stats: ContactStats::default(),
            timers: StepTimers::default(),
            external_force: Vec::new(),
            escape_margin: 0.0,
            blocks: Vec::new(),
        };
        dem.particles_changed();
        dem
    }

    /// Recomputes what is derived from the particle set (call after replacing particles).
    pub fn particles_changed(&mut self) {
        self.escape_margin = self
            .walls
            .iter()
            .map(|w| w.motion.max_excursion())
            .fold(0.0, f64::max)
            + self.particles.max_radius();
    }

    /// Adds particles (pouring). The lists are rebuilt before the next force evaluation.
    pub fn append(&mut self, more: &Particles) {
        self.particles.extend(more);
        let p = &self.particles;
        // keep the old rows, give the new particles empty rows; rebuilt before the next forces
        let last = *self.list.offsets.last().unwrap_or(&0);
        if self.list.offsets.is_empty() {
            self.list.offsets.push(0);
        }
        self.list.offsets.resize(p.len() + 1, last);
        self.list.reference.clear();
        self.particles_changed();
    }

    /// Forces at the current state; call once before the first step.
    pub fn initialize(&mut self) -> Result<()> {
        let fence = Fence::new(&self.settings.domain, self.escape_margin);
        let p = &self.particles;
        if let Some(i) = (0..p.len()).find(|&i| !fence.holds(p.position[i], p.velocity[i])) {
            return Err(self.escape_error(i));
        }
        self.rebuild_lists();
        check_external(&self.external_force, self.particles.len())?;
        let gravity = self.settings.gravity_at(self.time);
        let p = &mut self.particles;
        set_body_forces(
            &mut p.force,
            &mut p.torque,
            &p.mass,
            &self.external_force,
            gravity,
        );
        self.contact_forces();
        self.close(0.0)
    }

    fn rebuild_lists(&mut self) {
        let t0 = Instant::now();
        let p = &self.particles;
        self.list.build(
            &self.settings.domain,
            &p.position,
            &p.radius,
            &p.charge,
            &self.settings.long_range,
        );
        // wall candidates: particles that can reach the wall before the list is rebuilt
        let reach = self.settings.skin
            + self
                .settings
                .long_range
                .van_der_waals
                .map_or(0.0, |v| v.cutoff);
        for (wall, wc) in self.walls.iter().zip(self.wall_contacts.iter_mut()) {
            let excursion = 2.0 * wall.motion.max_excursion();
            let point = wall.point_at(self.time);
            let mut cand = Vec::new();
            let mut shear = Vec::new();
            let mut touching = Vec::new();
            let mut k = 0;
            for i in 0..p.len() {
                let dist = (p.position[i] - point).dot(wall.normal);
                if dist < p.radius[i] + reach + excursion {
                    while k < wc.candidates.len() && (wc.candidates[k] as usize) < i {
                        k += 1;
                    }
                    let old = k < wc.candidates.len() && wc.candidates[k] as usize == i;
                    cand.push(i as u32);
                    shear.push(if old { wc.shear[k] } else { Vec3::ZERO });
                    touching.push(old && wc.touching[k]);
                }
            }
            *wc = WallContacts {
                candidates: cand,
                shear,
                touching,
                force: Vec::new(),
                torque: Vec::new(),
            };
        }
        self.timers.neighbours += t0.elapsed().as_secs_f64();
    }

    /// One velocity-Verlet step of dt.
    pub fn step(&mut self) -> Result<()> {
        self.open()?;
        self.contact_forces();
        self.close(0.5 * self.settings.dt)
    }

    /// The opening half of a step: half-kick, drift, checks, body forces; the list rebuilt
    /// if stale.
    fn open(&mut self) -> Result<()> {
        let t0 = Instant::now();
        let dt = self.settings.dt;
        let half = 0.5 * dt;
        let domain = self.settings.domain;
        let fence = Fence::new(&domain, self.escape_margin);
        let limit = 0.25 * self.list.skin * self.list.skin;
        let valid_list = self.list.reference.len() == self.particles.len();
        let p = &mut self.particles;
        let reference = &self.list.reference;
        let n = p.len();
        let chunk = step_chunk(n);
        let periodic = domain.any_periodic();
        // the body force at the end of the step, where the pairs will add to it
        let gravity = self.settings.gravity_at((self.steps + 1) as f64 * dt);
        let external = &self.external_force[..];
        check_external(external, n)?;
        // kick, drift, body forces, and per chunk: first bad particle, whether the list is stale
        let checks: Vec<(Option<usize>, bool)> = (
            p.position.par_chunks_mut(chunk),
            p.velocity.par_chunks_mut(chunk),
            p.omega.par_chunks_mut(chunk),
            p.force.par_chunks_mut(chunk),
            p.torque.par_chunks_mut(chunk),
        )
            .into_par_iter()
            .enumerate()
            .map(|(c, (x, v, w, f, t))| {
                let lo = c * chunk;
                let m = &p.mass[lo..lo + x.len()];
                let inv_m = &p.inv_mass[lo..lo + x.len()];
                let inv_i = &p.inv_inertia[lo..lo + x.len()];
                // no branch on the checks inside the loop: any bad particle is looked up after
                let reference: &[Vec3] = if valid_list {
                    &reference[lo..lo + x.len()]
                } else {
                    &[]
                };
                let (all_inside, moved) = match periodic {
                    true => kick_drift::<true>(
                        &domain, &fence, half, dt, x, v, w, f, t, inv_m, inv_i, reference,
                    ),
                    false => kick_drift::<false>(
                        &domain, &fence, half, dt, x, v, w, f, t, inv_m, inv_i, reference,
                    ),
                };
                let ext = if external.is_empty() {
                    external
                } else {
                    &external[lo..lo + x.len()]
                };
                set_body_forces(f, t, m, ext, gravity);
                let bad = if all_inside {
                    None
                } else {
                    (0..x.len())
                        .find(|&o| !fence.holds(x[o], v[o]))
                        .map(|o| lo + o)
                };
                (bad, !valid_list || moved > limit)
            })
            .collect();
        self.time = (self.steps + 1) as f64 * dt;
        self.steps += 1;
        self.timers.integrate += t0.elapsed().as_secs_f64();
        if let Some(i) = checks.iter().find_map(|c| c.0) {
            return Err(self.escape_error(i));
        }
        if n > 0 && checks.iter().any(|c| c.1) {
            self.rebuild_lists();
        }
        Ok(())
    }

    fn escape_error(&self, i: usize) -> Error {
        let domain = self.settings.domain;
        let p = &self.particles;
        let x = p.position[i];
        let v = p.velocity[i];
        let what = if x.is_finite() && v.is_finite() {
            "particle left the domain"
        } else {
            "non-finite position or velocity (NaN)"
        };
        Error::unstable(
            what,
            format!(
                "particle id {} at ({:.6e}, {:.6e}, {:.6e}) m with velocity ({:.3e}, {:.3e}, {:.3e}) m/s, step {}, t = {:.6e} s; domain {:?} to {:?} m",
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
        )
    }

    /// The contact and long-range forces added to the body forces (block 0's pairs into the
    /// particles' arrays, the other blocks' and the walls' into buffers that
    /// [`Dem::close`] adds); the counters into `stats`.
    fn contact_forces(&mut self) {
        let periodic = self.settings.domain.any_periodic();
        match (self.settings.contact, periodic) {
            (ContactModel::Linear(law), false) => self.compute_forces_with::<_, false>(law),
            (ContactModel::Linear(law), true) => self.compute_forces_with::<_, true>(law),
            (ContactModel::Hertz(law), false) => self.compute_forces_with::<_, false>(law),
            (ContactModel::Hertz(law), true) => self.compute_forces_with::<_, true>(law),
        }
    }

    fn compute_forces_with<L: NormalLaw, const PERIODIC: bool>(&mut self, law: L) {
        let t0 = Instant::now();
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
        let avx2 = lanes::use_avx2();
        // the pair passes index particles by the list's entries unchecked: every entry is a
        // slot of the particle set the list was built for, which can only have grown since
        assert!(
            self.list.slots <= n,
            "neighbour list built for more particles than there are"
        );
        let offsets = &self.list.offsets;
        let neighbours = &self.list.neighbours;
        let p = &mut self.particles;
        let state = PairState {
            domain,
            dt,
            friction,
            position: &p.position,
            velocity: &p.velocity,
            omega: &p.omega,
            radius: &p.radius,
            mass: &p.mass,
            sqrt_mass: &p.sqrt_mass,
            offsets,
            neighbours,
            owner: &self.list.owner,
        };
        let charge = &p.charge[..];
        let (force, torque) = (&mut p.force, &mut p.torque);
        // Block 0 adds straight into the particles' forces (which hold the body forces), the
        // others into buffers (from their first row on) summed after.
        // The buffers are sized and cleared by their own tasks, in parallel.
        let mut particle_arrays = Some((&mut force[..], &mut torque[..]));
        let mut targets: Vec<Target> = self
            .blocks
            .iter_mut()
            .map(|buffer| Target {
                particles: particle_arrays.take(),
                buffer,
            })
            .collect();
        let mut shear_touch = split_blocks(
            offsets,
            &bounds,
            &mut self.list.shear,
            &mut self.list.touching,
        );

        let results: Vec<ContactStats> = targets
            .par_iter_mut()
            .zip(shear_touch.par_iter_mut())
            .enumerate()
            .map(|(b, (target, (shear, touching)))| {
                let (first_row, hi) = (bounds[b], bounds[b + 1]);
                let base = offsets[first_row] as usize;
                let BlockBuffer {
                    lo: buffer_lo,
                    force: buffer_force,
                    torque: buffer_torque,
                    scratch,
                } = &mut *target.buffer;
                *buffer_lo = first_row;
                buffer_force.clear();
                buffer_torque.clear();
                // where this block adds: index = particle slot - lo
                let (lo, bforce, btorque) = match target.particles.take() {
                    Some((f, t)) => (0, f, t),
                    None => {
                        // from the block's first row to its rows' last partner
                        let top = (first_row..hi)
                            .filter(|&i| offsets[i + 1] > offsets[i])
                            .map(|i| neighbours[offsets[i + 1] as usize - 1] as usize + 1)
                            .fold(hi, usize::max);
                        buffer_force.resize(top - first_row, Vec3::ZERO);
                        buffer_torque.resize(top - first_row, Vec3::ZERO);
                        (first_row, &mut buffer_force[..], &mut buffer_torque[..])
                    }
                };
                let mut stats = ContactStats::default();
                if !long_active {
                    let mut out = PairBlock {
                        lo,
                        base,
                        shear,
                        touching,
                        force: bforce,
                        torque: btorque,
                        scratch,
                    };
                    lanes::contacts::<L, PERIODIC>(
                        avx2,
                        &law,
                        &state,
                        first_row..hi,
                        &mut out,
                        &mut stats,
                    );
                    return stats;
                }
                for i in first_row..hi {
                    let (xi, vi, wi) = (state.position[i], state.velocity[i], state.omega[i]);
                    let (ri, mi, sqrt_mi) = (state.radius[i], state.mass[i], state.sqrt_mass[i]);
                    let mut fi = Vec3::ZERO;
                    let mut ti = Vec3::ZERO;
                    let (a, z) = (offsets[i] as usize, offsets[i + 1] as usize);
                    let row = neighbours[a..z]
                        .iter()
                        .zip(shear[a - base..z - base].iter_mut())
                        .zip(touching[a - base..z - base].iter_mut());
                    for ((&j, xi_t), touch) in row {
                        let j = j as usize;
                        let d = if PERIODIC {
                            domain.separation(xi, state.position[j])
                        } else {
                            xi - state.position[j]
                        };
                        let r2 = d.length_squared();
                        let rj = state.radius[j];
                        let rsum = ri + rj;
                        let mut f = Vec3::ZERO;
                        if r2 < rsum * rsum {
                            let r = r2.sqrt();
                            let normal = d * (1.0 / r);
                            let overlap = rsum - r;
                            let arm_i = ri - 0.5 * overlap;
                            let arm_j = rj - 0.5 * overlap;
                            let mj = state.mass[j];
                            let sqrt_m_eff = if mi == mj {
                                sqrt_mi * std::f64::consts::FRAC_1_SQRT_2
                            } else {
                                (mi * mj / (mi + mj)).sqrt()
                            };
                            let kin = ContactKinematics {
                                normal,
                                overlap,
                                relative_velocity: vi
                                    - state.velocity[j]
                                    - (arm_i * wi + arm_j * state.omega[j]).cross(normal),
                                sqrt_m_eff,
                                r_eff: ri * rj / rsum,
                            };
                            let (fc, ft) = contact_force(&law, friction, &kin, xi_t, dt);
                            f = fc;
                            if ft != Vec3::ZERO {
                                let tn = normal.cross(ft);
                                ti -= arm_i * tn;
                                btorque[j - lo] -= arm_j * tn;
                            }
                            if !*touch {
                                *touch = true;
                                stats.collisions += 1;
                            }
                            stats.contacts += 1;
                            let rmin = ri.min(rj);
                            if overlap > stats.max_overlap_ratio * rmin {
                                stats.max_overlap_ratio = overlap / rmin;
                            }
                        } else if *touch {
                            *touch = false;
                            *xi_t = Vec3::ZERO;
                        }
                        if long_active {
                            let r = r2.sqrt();
                            if let Some(c) = long_range.coulomb {
                                f += c.force(charge[i], charge[j], d, r);
                            }
                            if let Some(v) = long_range.van_der_waals {
                                let mag = v.magnitude(r - rsum, ri * rj / rsum);
                                f -= (mag / r) * d;
                            }
                        }
                        if f != Vec3::ZERO {
                            fi += f;
                            bforce[j - lo] -= f;
                        }
                    }
                    bforce[i - lo] += fi;
                    btorque[i - lo] += ti;
                }
                stats
            })
            .collect();
        drop(shear_touch);
        drop(targets);
        let t1 = Instant::now();
        self.timers.pairs += (t1 - t0).as_secs_f64();

        let mut stats = ContactStats {
            collisions: self.stats.collisions,
            ..Default::default()
        };
        for s in &results {
            stats.contacts += s.contacts;
            stats.collisions += s.collisions;
            stats.max_overlap_ratio = stats.max_overlap_ratio.max(s.max_overlap_ratio);
        }

        // Walls: only the candidates found at the last rebuild, in slot order.
        let t = self.time;
        let vdw = long_range.van_der_waals;
        let p = &self.particles;
        // one task per wall; the counters are summed and maximised in wall order after
        let per_wall: Vec<(usize, f64)> = self
            .walls
            .par_iter()
            .zip(self.wall_contacts.par_iter_mut())
            .zip(self.wall_force.par_iter_mut())
            .map(|((wall, wc), reaction)| {
                let point = wall.point_at(t);
                let wall_velocity = wall.motion.velocity(t);
                let normal = wall.normal;
                let mut total = Vec3::ZERO;
                let (mut touching, mut max_ratio) = (0usize, 0.0f64);
                wc.force.clear();
                wc.force.resize(wc.candidates.len(), Vec3::ZERO);
                wc.torque.clear();
                wc.torque.resize(wc.candidates.len(), Vec3::ZERO);
                for (k, &i) in wc.candidates.iter().enumerate() {
                    let i = i as usize;
                    let radius = p.radius[i];
                    let dist = (p.position[i] - point).dot(normal);
                    let mut fw = Vec3::ZERO;
                    if dist < radius {
                        let overlap = radius - dist;
                        let arm = radius - 0.5 * overlap;
                        let kin = ContactKinematics {
                            normal,
                            overlap,
                            relative_velocity: p.velocity[i]
                                - wall_velocity
                                - (arm * p.omega[i]).cross(normal),
                            sqrt_m_eff: p.sqrt_mass[i],
                            r_eff: radius,
                        };
                        let (fc, ft) =
                            contact_force(&law, wall.friction, &kin, &mut wc.shear[k], dt);
                        fw = fc;
                        wc.torque[k] = -arm * normal.cross(ft);
                        wc.touching[k] = true;
                        touching += 1;
                        max_ratio = max_ratio.max(overlap / radius);
                    } else if wc.touching[k] {
                        wc.touching[k] = false;
                        wc.shear[k] = Vec3::ZERO;
                    }
                    if let Some(v) = vdw {
                        fw -= v.magnitude(dist - radius, radius) * normal;
                    }
                    wc.force[k] = fw;
                    total -= fw;
                }
                *reaction = total;
                (touching, max_ratio)
            })
            .collect();
        for (touching, max_ratio) in per_wall {
            stats.wall_contacts += touching;
            stats.max_overlap_ratio = stats.max_overlap_ratio.max(max_ratio);
        }
        self.timers.walls += t1.elapsed().as_secs_f64();
        self.stats = stats;
    }

    /// The closing half of a step: per particle, (the body force + block 0's pairs, already
    /// there) + the other blocks' buffers in block order + the walls in wall order, then the
    /// half-kick by `kick` (s; none for 0). Stops at an overlap above the limit.
    fn close(&mut self, kick: f64) -> Result<()> {
        let t2 = Instant::now();
        let blocks = &self.blocks[1..];
        let walls = &self.wall_contacts;
        let p = &mut self.particles;
        let chunk = step_chunk(p.len());
        (
            p.force.par_chunks_mut(chunk),
            p.torque.par_chunks_mut(chunk),
            p.velocity.par_chunks_mut(chunk),
            p.omega.par_chunks_mut(chunk),
        )
            .into_par_iter()
            .enumerate()
            .for_each(|(c, (force, torque, v, w))| {
                let lo = c * chunk;
                let hi = lo + force.len();
                add_parts(lo, force, torque, blocks, walls);
                if kick != 0.0 {
                    let (inv_m, inv_i) = (&p.inv_mass[lo..hi], &p.inv_inertia[lo..hi]);
                    self::kick(kick, v, w, force, torque, inv_m, inv_i);
                }
            });
        self.timers.reduce += t2.elapsed().as_secs_f64();
        if self.stats.max_overlap_ratio > self.settings.max_overlap {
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

/// Where a particle may be: per axis the lowest and highest coordinate, the box widened by
/// the escape margin on bounded axes, +-`f64::MAX` on periodic ones (there only finiteness
/// counts).
#[derive(Clone, Copy)]
struct Fence {
    /// m
    lo: [f64; 3],
    /// m
    hi: [f64; 3],
}

impl Fence {
    fn new(domain: &Domain, margin: f64) -> Self {
        let axis = |k: usize, side: f64, bound: f64| {
            if domain.periodic[k] {
                side * f64::MAX
            } else {
                bound + side * margin
            }
        };
        Fence {
            lo: std::array::from_fn(|k| axis(k, -1.0, domain.lo[k])),
            hi: std::array::from_fn(|k| axis(k, 1.0, domain.hi[k])),
        }
    }

    /// Whether position `x` is within the fence and finite, and velocity `v` finite (a NaN
    /// fails every comparison).
    #[inline(always)]
    fn holds(&self, x: Vec3, v: Vec3) -> bool {
        // bitwise, not short-circuit: no branches in the integration loop
        let mut ok = true;
        for k in 0..3 {
            ok &= (x[k] >= self.lo[k]) & (x[k] <= self.hi[k]) & (v[k].abs() <= f64::MAX);
        }
        ok
    }
}

/// The opening half of a step over one chunk of particles: half-kick with the forces of
/// the last step, drift (wrapped into periodic boxes); returns whether every particle stays
/// within the fence and the largest squared distance (m^2) from the positions in
/// `reference` (the neighbour list's; 0 if it is empty). The slices are cut to one length
/// first so that the loop carries no bounds checks.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn kick_drift<const PERIODIC: bool>(
    domain: &Domain,
    fence: &Fence,
    half: f64,
    dt: f64,
    x: &mut [Vec3],
    v: &mut [Vec3],
    w: &mut [Vec3],
    f: &[Vec3],
    t: &[Vec3],
    inv_m: &[f64],
    inv_i: &[f64],
    reference: &[Vec3],
) -> (bool, f64) {
    let n = x.len();
    let (v, w, f, t) = (&mut v[..n], &mut w[..n], &f[..n], &t[..n]);
    let (inv_m, inv_i) = (&inv_m[..n], &inv_i[..n]);
    let (domain, fence) = (*domain, *fence);
    let mut all_inside = true;
    for o in 0..n {
        v[o] += (half * inv_m[o]) * f[o];
        w[o] += (half * inv_i[o]) * t[o];
        let moved = x[o] + dt * v[o];
        x[o] = if PERIODIC { domain.wrap(moved) } else { moved };
        all_inside &= fence.holds(x[o], v[o]);
    }
    // the largest displacement by a plain comparison (a NaN, which the fence has caught,
    // is passed over as f64::max would): no NaN-aware max on the loop's critical path
    let mut moved = 0.0f64;
    for (&x, &r) in x.iter().zip(reference) {
        let d = if PERIODIC {
            domain.separation(x, r)
        } else {
            x - r
        };
        let d2 = d.length_squared();
        moved = if d2 > moved { d2 } else { moved };
    }
    (all_inside, moved)
}

/// Adds to the forces and torques of particles `lo..lo + force.len()` the other pair
/// blocks' sums (in block order) and the wall contacts (in wall order).
fn add_parts(
    lo: usize,
    force: &mut [Vec3],
    torque: &mut [Vec3],
    blocks: &[BlockBuffer],
    walls: &[WallContacts],
) {
    let hi = lo + force.len();
    for b in blocks {
        let (a, z) = (lo.max(b.lo), hi.min(b.lo + b.force.len()));
        if a < z {
            add_into(&mut force[a - lo..z - lo], &b.force[a - b.lo..z - b.lo]);
            add_into(&mut torque[a - lo..z - lo], &b.torque[a - b.lo..z - b.lo]);
        }
    }
    for wc in walls {
        let from = wc.candidates.partition_point(|&i| (i as usize) < lo);
        for k in from..wc.candidates.len() {
            let i = wc.candidates[k] as usize;
            if i >= hi {
                break;
            }
            force[i - lo] += wc.force[k];
            torque[i - lo] += wc.torque[k];
        }
    }
}

/// The half-kick by `by` (s): v += by f / m, omega += by torque / I.
#[inline(always)]
fn kick(
    by: f64,
    v: &mut [Vec3],
    w: &mut [Vec3],
    force: &[Vec3],
    torque: &[Vec3],
    inv_m: &[f64],
    inv_i: &[f64],
) {
    for ((v, &f), &im) in v.iter_mut().zip(force).zip(inv_m) {
        *v += (by * im) * f;
    }
    for ((w, &t), &ii) in w.iter_mut().zip(torque).zip(inv_i) {
        *w += (by * ii) * t;
    }
}

/// `into[k] += from[k]` for every k.
#[inline(always)]
fn add_into(into: &mut [Vec3], from: &[Vec3]) {
    for (a, &b) in into.iter_mut().zip(from) {
        *a += b;
    }
}

/// One block of the pair loop: where it adds its forces and torques (block 0: the
/// particles' own arrays; the others: their buffer, sized by their task), its scratch.
struct Target<'a> {
    particles: Option<(&'a mut [Vec3], &'a mut [Vec3])>,
    buffer: &'a mut BlockBuffer,
}

/// force = m gravity (+ the external force, if any), torque = 0: the body forces the
/// contacts are added to.
#[inline(always)]
fn set_body_forces(
    force: &mut [Vec3],
    torque: &mut [Vec3],
    mass: &[f64],
    external: &[Vec3],
    gravity: Vec3,
) {
    for (f, &m) in force.iter_mut().zip(mass) {
        *f = m * gravity;
    }
    for (f, &e) in force.iter_mut().zip(external) {
        *f += e;
    }
    torque.fill(Vec3::ZERO);
}

/// The external forces are one per particle, or none.
fn check_external(external: &[Vec3], n: usize) -> Result<()> {
    if !external.is_empty() && external.len() != n {
        return Err(Error::input(
            "external_force",
            external.len(),
            format!("one force per particle is needed ({n})"),
        ));
    }
    Ok(())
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
