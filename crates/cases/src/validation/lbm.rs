//! Validation of the lattice Boltzmann solver: the cavity case of the CFD solver
//! (`examples/cavity.toml` with `fluid.solver = "lbm"`) against Ghia, Ghia & Shin (1982);
//! plane Poiseuille flow (TRT exact for Lambda = 3/16, BGK second order); the decaying
//! Taylor-Green vortex (2-D) and Arnold-Beltrami-Childress flow (3-D).

use super::cfd::cavity_validation;
use super::{Check, Curve, Plot, Validation};
use granflow_core::Result;
use granflow_fluid::lbm::Collision;
use granflow_fluid::lbm::analytic::{Vortex, poiseuille_error, vortex, vortex_orders};

const SRC_GINZBURG: &str =
    "Ginzburg, Verhaeghe & d'Humieres (2008), Commun. Comput. Phys. 3:427 (TRT, Lambda = 3/16)";

pub fn validate_cavity() -> Result<Validation> {
    cavity_validation(
        "lbm-cavity",
        "Lattice Boltzmann (D2Q9 TRT) lid-driven cavity at Re = 100 and 400 on 128 x 128 against Ghia et al. (1982)",
        &["fluid.solver=\"lbm\"".into()],
    )
}

pub fn validate_poiseuille() -> Result<Validation> {
    let mut val = Validation {
        name: "lbm-poiseuille".into(),
        title: "Lattice Boltzmann plane Poiseuille flow between halfway bounce-back walls".into(),
        ..Default::default()
    };
    let trt = Collision::Trt { magic: 3.0 / 16.0 };
    for tau in [0.6, 1.0, 2.5] {
        val.checks.push(Check::absolute(
            format!("TRT Lambda = 3/16, tau = {tau}, 16 cells: max abs(u - u_exact) / u_max"),
            poiseuille_error(16, tau, trt),
            0.0,
            1e-10,
            SRC_GINZBURG,
        ));
    }
    let ns = [8usize, 16, 32];
    let errors: Vec<f64> = ns
        .iter()
        .map(|&n| poiseuille_error(n, 1.5, Collision::Bgk))
        .collect();
    for k in 0..2 {
        val.checks.push(Check::absolute(
            format!(
                "BGK tau = 1.5: order of the wall-slip error, {} -> {} cells (at least 1.9)",
                ns[k],
                ns[k + 1]
            ),
            (errors[k] / errors[k + 1]).log2(),
            2.0,
            0.1,
            "He, Zou, Luo & Dembo (1997), J. Stat. Phys. 87:115: slip error ~ (tau - 1/2)^2 / N^2",
        ));
    }
    val.plots.push(Plot {
        file: "lbm_poiseuille_bgk.png".into(),
        title: "BGK Poiseuille (tau = 1.5): max error against cells across".into(),
        x_label: "cells across".into(),
        y_label: "max abs(u - u_exact) / u_max".into(),
        curves: vec![
            Curve {
                label: "granflow BGK".into(),
                points: ns
                    .iter()
                    .map(|&n| n as f64)
                    .zip(errors.iter().copied())
                    .collect(),
                markers: true,
            },
            Curve {
                label: "slope 2".into(),
                points: ns
                    .iter()
                    .map(|&n| (n as f64, errors[0] * (8.0 / n as f64).powi(2)))
                    .collect(),
                markers: false,
            },
        ],
        log_y: true,
    });
    Ok(val)
}

pub fn validate_vortex() -> Result<Validation> {
    let mut val = Validation {
        name: "lbm-vortex".into(),
        title: "Lattice Boltzmann decaying vortices: Taylor-Green (2-D) and ABC flow (3-D)".into(),
        ..Default::default()
    };
    let src_tg = "Taylor & Green (1937): u ~ exp(-2 nu k^2 t)";
    let src_abc = "ABC (Beltrami) flow, an exact Navier-Stokes solution: u ~ exp(-nu k^2 t)";
    for (collision, name) in [
        (Collision::Bgk, "BGK"),
        (Collision::Trt { magic: 0.25 }, "TRT 1/4"),
    ] {
        let (r, _) = vortex(Vortex::TaylorGreen, 32, 0.8, 0.02, collision);
        val.checks.push(Check::relative(
            format!("Taylor-Green 32^2 {name}: decay rate / exact"),
            r,
            1.0,
            0.005,
            src_tg,
        ));
        let ns = [16usize, 32, 64];
        let (_, orders) = vortex_orders(Vortex::TaylorGreen, &ns, 0.8, 0.64, collision);
        for (k, order) in orders.into_iter().enumerate() {
            val.checks.push(Check::absolute(
                format!(
                    "Taylor-Green {name}: order of the velocity error {} -> {} (at least 1.9)",
                    ns[k],
                    ns[k + 1]
                ),
                order,
                2.0,
                0.1,
                src_tg,
            ));
        }
    }
    let (r, _) = vortex(Vortex::Abc, 24, 0.8, 0.02, Collision::Bgk);
    val.checks.push(Check::relative(
        "ABC flow 24^3 D3Q19 BGK: decay rate / exact",
        r,
        1.0,
        0.005,
        src_abc,
    ));
    let ns = [12usize, 24, 48];
    let trt = Collision::Trt { magic: 3.0 / 16.0 };
    let (_, orders) = vortex_orders(Vortex::Abc, &ns, 0.8, 0.24, trt);
    for (k, order) in orders.into_iter().enumerate() {
        val.checks.push(Check::absolute(
            format!(
                "ABC flow D3Q19 TRT: order of the velocity error {} -> {} (at least 1.9)",
                ns[k],
                ns[k + 1]
            ),
            order,
            2.0,
            0.1,
            src_abc,
        ));
    }
    val.notes.push(
        "Orders are measured under diffusive scaling (tau fixed, u0 ~ 1/n) from lattice Mach 0.07 (16^2) and 0.035 (12^3) down; the start state carries the exact pressure of each vortex."
            .into(),
    );
    Ok(val)
}
