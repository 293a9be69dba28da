//! Reader for LAMMPS data files of `atom_style sphere` (and LIGGGHTS `granular`), SI units:
//! `Atoms` lines `id type diameter density x y z [ix iy iz]`, `Velocities` lines
//! `id vx vy vz wx wy wz` (LAMMPS manual, read_data command). Users coming from LAMMPS or
//! LIGGGHTS can start granflow from the very files they have.

use granflow_core::{Error, Result, Vec3};
use std::collections::HashMap;

/// One atom of the data file.
#[derive(Debug, Clone, PartialEq)]
pub struct DataAtom {
    pub id: u64,
    pub kind: u32,
    /// m
    pub diameter: f64,
    /// kg/m^3
    pub density: f64,
    pub position: Vec3,
    pub velocity: Vec3,
    pub omega: Vec3,
}

/// The contents of a data file that granflow uses.
#[derive(Debug, Clone, PartialEq)]
pub struct DataFile {
    pub lo: Vec3,
    pub hi: Vec3,
    pub atoms: Vec<DataAtom>,
}

fn parse_f64(path: &str, line_no: usize, s: &str) -> Result<f64> {
    s.parse::<f64>().map_err(|_| {
        Error::input(
            "particles.from_lammps_data",
            path,
            format!("line {line_no}: `{s}` is not a number"),
        )
    })
}

/// Parses the text of a data file; `path` names it in errors.
pub fn parse(text: &str, path: &str) -> Result<DataFile> {
    let err = |line: usize, why: &str| {
        Error::input(
            "particles.from_lammps_data",
            path,
            format!("line {line}: {why}"),
        )
    };
    let mut lo = Vec3::ZERO;
    let mut hi = Vec3::ZERO;
    let mut natoms: Option<usize> = None;
    let mut atoms: Vec<DataAtom> = Vec::new();
    let mut index: HashMap<u64, usize> = HashMap::new();
    let mut section = "";
    for (k, raw) in text.lines().enumerate() {
        let line_no = k + 1;
        if k == 0 {
            continue; // the first line is a title
        }
        let line = raw.split('#').next().unwrap().trim();
        if line.is_empty() {
            continue;
        }
        let words: Vec<&str> = line.split_whitespace().collect();
        match words[0] {
            "Atoms" | "Velocities" => {
                section = if words[0] == "Atoms" {
                    "atoms"
                } else {
                    "velocities"
                };
                continue;
            }
            "Masses" | "Pair" | "Bonds" | "Angles" | "Ellipsoids" => {
                section = "skip";
                continue;
            }
            _ => {}
        }
        match section {
            "" => {
                if words.len() >= 2 && words[1] == "atoms" {
                    natoms = Some(
                        words[0]
                            .parse()
                            .map_err(|_| err(line_no, "bad atom count"))?,
                    );
                } else if words.len() >= 4 && words[2].ends_with("lo") && words[3].ends_with("hi") {
                    let axis = match words[2] {
                        "xlo" => 0,
                        "ylo" => 1,
                        "zlo" => 2,
                        _ => return Err(err(line_no, "unknown box line")),
                    };
                    lo[axis] = parse_f64(path, line_no, words[0])?;
                    hi[axis] = parse_f64(path, line_no, words[1])?;
                }
            }
            "atoms" => {
                if words.len() < 7 {
                    return Err(err(
                        line_no,
                        "an Atoms line of atom_style sphere needs: id type diameter density x y z",
                    ));
                }
                let id: u64 = words[0].parse().map_err(|_| err(line_no, "bad atom id"))?;
                let kind: u32 = words[1]
                    .parse()
                    .map_err(|_| err(line_no, "bad atom type"))?;
                let f = |s| parse_f64(path, line_no, s);
                let atom = DataAtom {
                    id,
                    kind,
                    diameter: f(words[2])?,
                    density: f(words[3])?,
                    position: Vec3::new(f(words[4])?, f(words[5])?, f(words[6])?),
                    velocity: Vec3::ZERO,
                    omega: Vec3::ZERO,
                };
                if !(atom.diameter > 0.0 && atom.density > 0.0) {
                    return Err(err(
                        line_no,
                        "diameter and density must be positive (point particles are not supported)",
                    ));
                }
                if index.insert(id, atoms.len()).is_some() {
                    return Err(err(line_no, "duplicate atom id"));
                }
                atoms.push(atom);
            }
            "velocities" => {
                if words.len() < 7 {
                    return Err(err(
                        line_no,
                        "a Velocities line needs: id vx vy vz wx wy wz",
                    ));
                }
                let id: u64 = words[0].parse().map_err(|_| err(line_no, "bad atom id"))?;
                let f = |s| parse_f64(path, line_no, s);
                let &i = index
                    .get(&id)
                    .ok_or_else(|| err(line_no, "velocity for an unknown atom id"))?;
                atoms[i].velocity = Vec3::new(f(words[1])?, f(words[2])?, f(words[3])?);
                atoms[i].omega = Vec3::new(f(words[4])?, f(words[5])?, f(words[6])?);
            }
            _ => {}
        }
    }
    if let Some(n) = natoms
        && n != atoms.len()
    {
        return Err(Error::input(
            "particles.from_lammps_data",
            path,
            format!(
                "the header says {n} atoms but the Atoms section has {}",
                atoms.len()
            ),
        ));
    }
    Ok(DataFile { lo, hi, atoms })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_sphere_atoms_and_velocities() {
        let text = "title\n\n2 atoms\n2 atom types\n\n0.0 1e-2 xlo xhi\n0 1e-2 ylo yhi\n0 2e-2 zlo zhi\n\nAtoms\n\n\
                    1 1 1e-3 2500 1e-3 2e-3 3e-3\n2 1 1e-3 2500 5e-3 5e-3 5e-3 0 0 0\n\nVelocities\n\n2 0.1 0 -0.2 0 0 1\n1 0 0 0 0 0 0\n";
        let d = parse(text, "t.data").unwrap();
        assert_eq!(d.atoms.len(), 2);
        assert_eq!(d.hi.z, 2e-2);
        assert_eq!(d.atoms[1].velocity, Vec3::new(0.1, 0.0, -0.2));
        assert_eq!(d.atoms[1].omega.z, 1.0);
        assert!(parse("t\n3 atoms\nAtoms\n1 1 1e-3 2500 0 0 0\n", "x").is_err());
    }
}
