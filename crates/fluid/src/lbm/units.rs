//! Conversion between SI and lattice units.
//!
//! A lattice with spacing dx (m), time step dt (s) and reference density rho0 (kg/m^3) maps
//! velocity by dx/dt, kinematic viscosity by dx^2/dt, acceleration by dx/dt^2 and pressure
//! by rho0 dx^2/dt^2; the lattice pressure is p = c_s^2 (rho - 1) with c_s^2 = 1/3
//! (Krueger et al. 2017, "The Lattice Boltzmann Method", chapter 7).

/// The scales of one lattice.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LatticeUnits {
    /// lattice spacing, m
    pub dx: f64,
    /// time step, s
    pub dt: f64,
    /// reference density, kg/m^3
    pub density: f64,
}

impl LatticeUnits {
    /// m/s per lattice velocity unit
    pub fn velocity(&self) -> f64 {
        self.dx / self.dt
    }
    /// m^2/s per lattice viscosity unit
    pub fn viscosity(&self) -> f64 {
        self.dx * self.dx / self.dt
    }
    /// m/s^2 per lattice acceleration unit
    pub fn acceleration(&self) -> f64 {
        self.dx / (self.dt * self.dt)
    }
    /// Pa per lattice pressure unit
    pub fn pressure(&self) -> f64 {
        self.density * self.velocity() * self.velocity()
    }
    /// The relaxation time that gives the kinematic viscosity `nu` (m^2/s).
    pub fn tau(&self, nu: f64) -> f64 {
        0.5 + 3.0 * nu / self.viscosity()
    }
    /// The SI pressure (gauge, Pa) of lattice density `rho`.
    pub fn pressure_of_density(&self, rho: f64) -> f64 {
        (rho - 1.0) / 3.0 * self.pressure()
    }
    /// The lattice density of the SI gauge pressure `p` (Pa).
    pub fn density_of_pressure(&self, p: f64) -> f64 {
        1.0 + 3.0 * p / self.pressure()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn conversions_invert() {
        let u = LatticeUnits {
            dx: 1e-3,
            dt: 2e-5,
            density: 1.2,
        };
        let p = 3.7;
        assert!((u.pressure_of_density(u.density_of_pressure(p)) - p).abs() < 1e-12);
        // nu = (tau - 1/2) / 3 in lattice units
        let nu = 1.5e-5;
        assert!(((u.tau(nu) - 0.5) / 3.0 * u.viscosity() - nu).abs() < 1e-18);
    }
}
