//! Particles as a struct of arrays: one `Vec` per property, index = particle slot.
//!
//! Spheres only: moment of inertia I = 2/5 m R^2 (solid sphere).

use granflow_core::Vec3;

/// All particle state, SI units.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Particles {
    /// Persistent identity (slot order may change; ids do not). 1-based like LAMMPS atom ids.
    pub id: Vec<u64>,
    /// m
    pub position: Vec<Vec3>,
    /// m/s
    pub velocity: Vec<Vec3>,
    /// rad/s
    pub omega: Vec<Vec3>,
    /// N (total force of the last evaluation, gravity included)
    pub force: Vec<Vec3>,
    /// N m
    pub torque: Vec<Vec3>,
    /// m
    pub radius: Vec<f64>,
    /// kg
    pub mass: Vec<f64>,
    /// kg m^2
    pub inertia: Vec<f64>,
    /// 1/mass, 1/kg (kept with `mass`: the integrator multiplies instead of dividing)
    pub inv_mass: Vec<f64>,
    /// 1/inertia, 1/(kg m^2)
    pub inv_inertia: Vec<f64>,
    /// sqrt(mass), kg^1/2 (the dashpot of a restitution-given contact scales with it)
    pub sqrt_mass: Vec<f64>,
    /// C
    pub charge: Vec<f64>,
    /// index into the case's species list
    pub species: Vec<u32>,
}

impl Particles {
    pub fn len(&self) -> usize {
        self.position.len()
    }

    pub fn is_empty(&self) -> bool {
        self.position.is_empty()
    }

    /// Appends one sphere of radius `radius` (m) and density `density` (kg/m^3) at rest.
    #[allow(clippy::too_many_arguments)]
    pub fn push(
        &mut self,
        id: u64,
        position: Vec3,
        velocity: Vec3,
        omega: Vec3,
        radius: f64,
        density: f64,
        charge: f64,
        species: u32,
    ) {
        let mass = density * 4.0 / 3.0 * std::f64::consts::PI * radius.powi(3);
        self.id.push(id);
        self.position.push(position);
        self.velocity.push(velocity);
        self.omega.push(omega);
        self.force.push(Vec3::ZERO);
        self.torque.push(Vec3::ZERO);
        self.radius.push(radius);
        self.mass.push(mass);
        self.inertia.push(0.4 * mass * radius * radius);
        self.inv_mass.push(1.0 / mass);
        self.inv_inertia.push(1.0 / (0.4 * mass * radius * radius));
        self.sqrt_mass.push(mass.sqrt());
        self.charge.push(charge);
        self.species.push(species);
    }

    /// Appends all particles of `more`.
    pub fn extend(&mut self, more: &Particles) {
        self.id.extend_from_slice(&more.id);
        self.position.extend_from_slice(&more.position);
        self.velocity.extend_from_slice(&more.velocity);
        self.omega.extend_from_slice(&more.omega);
        self.force.extend_from_slice(&more.force);
        self.torque.extend_from_slice(&more.torque);
        self.radius.extend_from_slice(&more.radius);
        self.mass.extend_from_slice(&more.mass);
        self.inertia.extend_from_slice(&more.inertia);
        self.inv_mass.extend_from_slice(&more.inv_mass);
        self.inv_inertia.extend_from_slice(&more.inv_inertia);
        self.sqrt_mass.extend_from_slice(&more.sqrt_mass);
        self.charge.extend_from_slice(&more.charge);
        self.species.extend_from_slice(&more.species);
    }

    /// Recomputes `inv_mass`, `inv_inertia` and `sqrt_mass` from `mass` and `inertia`.
    pub fn update_inverses(&mut self) {
        self.inv_mass = self.mass.iter().map(|m| 1.0 / m).collect();
        self.inv_inertia = self.inertia.iter().map(|i| 1.0 / i).collect();
        self.sqrt_mass = self.mass.iter().map(|m| m.sqrt()).collect();
    }

    /// Largest radius, m (0 for no particles).
    pub fn max_radius(&self) -> f64 {
        self.radius.iter().copied().fold(0.0, f64::max)
    }

    /// Total solid volume, m^3.
    pub fn volume(&self) -> f64 {
        self.radius
            .iter()
            .map(|r| 4.0 / 3.0 * std::f64::consts::PI * r.powi(3))
            .sum()
    }

    pub fn total_mass(&self) -> f64 {
        self.mass.iter().sum()
    }
}
