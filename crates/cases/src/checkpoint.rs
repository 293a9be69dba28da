//! Checkpoints: the complete state of a run in one binary file, so that a restart continues
//! bit for bit. Layout: magic `GFCK`, format version (u32), a length-prefixed JSON header
//! (case text, step, time, pour and probe state), then length-prefixed little-endian arrays of
//! every particle property, the Verlet list with its contact history, the wall histories and
//! the last forces (velocity Verlet's first half-kick needs them).

use granflow_core::{Error, Result, Vec3};
use granflow_solid::Dem;
use serde::{Deserialize, Serialize};
use std::io::{Read, Write};
use std::path::Path;

const MAGIC: &[u8; 4] = b"GFCK";
const VERSION: u32 = 1;

/// The JSON header of a checkpoint.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Header {
    pub granflow_version: String,
    /// the case as run (TOML, overrides applied)
    pub case: String,
    pub steps: u64,
    /// s
    pub time: f64,
    /// s
    pub dt: f64,
    pub collisions: u64,
    pub list_builds: u64,
    /// state of the run driver (pour, probes, output counters), opaque here
    pub driver: serde_json::Value,
}

struct Out<W: Write>(W);

impl<W: Write> Out<W> {
    fn bytes(&mut self, b: &[u8]) -> std::io::Result<()> {
        self.0.write_all(&(b.len() as u64).to_le_bytes())?;
        self.0.write_all(b)
    }
    fn f64s(&mut self, v: &[f64]) -> std::io::Result<()> {
        let mut b = Vec::with_capacity(v.len() * 8);
        v.iter().for_each(|x| b.extend_from_slice(&x.to_le_bytes()));
        self.bytes(&b)
    }
    fn vec3s(&mut self, v: &[Vec3]) -> std::io::Result<()> {
        let mut b = Vec::with_capacity(v.len() * 24);
        v.iter().for_each(|x| {
            x.to_array()
                .iter()
                .for_each(|c| b.extend_from_slice(&c.to_le_bytes()))
        });
        self.bytes(&b)
    }
    fn u64s(&mut self, v: &[u64]) -> std::io::Result<()> {
        let mut b = Vec::with_capacity(v.len() * 8);
        v.iter().for_each(|x| b.extend_from_slice(&x.to_le_bytes()));
        self.bytes(&b)
    }
    fn u32s(&mut self, v: &[u32]) -> std::io::Result<()> {
        let mut b = Vec::with_capacity(v.len() * 4);
        v.iter().for_each(|x| b.extend_from_slice(&x.to_le_bytes()));
        self.bytes(&b)
    }
    fn bools(&mut self, v: &[bool]) -> std::io::Result<()> {
        let b: Vec<u8> = v.iter().map(|&x| x as u8).collect();
        self.bytes(&b)
    }
}

struct In<'a> {
    data: &'a [u8],
    at: usize,
    path: String,
}

impl In<'_> {
    fn bad(&self, why: &str) -> Error {
        Error::input(
            "--restart",
            &self.path,
            format!("not a readable granflow checkpoint: {why}"),
        )
    }
    fn bytes(&mut self) -> Result<&[u8]> {
        if self.at + 8 > self.data.len() {
            return Err(self.bad("truncated"));
        }
        let n = u64::from_le_bytes(self.data[self.at..self.at + 8].try_into().unwrap()) as usize;
        self.at += 8;
        if self.at + n > self.data.len() {
            return Err(self.bad("truncated"));
        }
        let s = &self.data[self.at..self.at + n];
        self.at += n;
        Ok(s)
    }
    fn f64s(&mut self) -> Result<Vec<f64>> {
        Ok(self
            .bytes()?
            .chunks_exact(8)
            .map(|c| f64::from_le_bytes(c.try_into().unwrap()))
            .collect())
    }
    fn vec3s(&mut self) -> Result<Vec<Vec3>> {
        Ok(self
            .f64s()?
            .chunks_exact(3)
            .map(|c| Vec3::new(c[0], c[1], c[2]))
            .collect())
    }
    fn u64s(&mut self) -> Result<Vec<u64>> {
        Ok(self
            .bytes()?
            .chunks_exact(8)
            .map(|c| u64::from_le_bytes(c.try_into().unwrap()))
            .collect())
    }
    fn u32s(&mut self) -> Result<Vec<u32>> {
        Ok(self
            .bytes()?
            .chunks_exact(4)
            .map(|c| u32::from_le_bytes(c.try_into().unwrap()))
            .collect())
    }
    fn bools(&mut self) -> Result<Vec<bool>> {
        Ok(self.bytes()?.iter().map(|&b| b != 0).collect())
    }
}

/// Writes `dem` and the header to `path` (through a temporary file, then renamed, so that a
/// failure never leaves a half-written checkpoint under the final name).
pub fn write(path: &Path, header: &Header, dem: &Dem) -> Result<()> {
    write_with(path, header, |o| {
        let p = &dem.particles;
        o.u64s(&p.id)?;
        o.vec3s(&p.position)?;
        o.vec3s(&p.velocity)?;
        o.vec3s(&p.omega)?;
        o.vec3s(&p.force)?;
        o.vec3s(&p.torque)?;
        o.f64s(&p.radius)?;
        o.f64s(&p.mass)?;
        o.f64s(&p.inertia)?;
        o.f64s(&p.charge)?;
        o.u32s(&p.species)?;
        o.u32s(&dem.list.offsets)?;
        o.u32s(&dem.list.neighbours)?;
        o.vec3s(&dem.list.shear)?;
        o.bools(&dem.list.touching)?;
        o.vec3s(&dem.list.reference)?;
        for wc in &dem.wall_contacts {
            o.u32s(&wc.candidates)?;
            o.vec3s(&wc.shear)?;
            o.bools(&wc.touching)?;
        }
        o.vec3s(&dem.wall_force)
    })
}

/// The framing shared by every checkpoint: magic, version and header, then `body`, written
/// to a temporary file that is renamed once complete.
fn write_with(
    path: &Path,
    header: &Header,
    body: impl FnOnce(&mut Out<std::io::BufWriter<std::fs::File>>) -> std::io::Result<()>,
) -> Result<()> {
    let tmp = path.with_extension("partial");
    let io = |e: std::io::Error| Error::io(path.display(), e);
    {
        let file = std::fs::File::create(&tmp).map_err(io)?;
        let mut o = Out(std::io::BufWriter::new(file));
        (|| -> std::io::Result<()> {
            o.0.write_all(MAGIC)?;
            o.0.write_all(&VERSION.to_le_bytes())?;
            o.bytes(serde_json::to_string(header).unwrap().as_bytes())?;
            body(&mut o)?;
            o.0.flush()
        })()
        .map_err(io)?;
    }
    std::fs::rename(&tmp, path).map_err(io)
}

/// The checkpoint of the highest step in `dir` (`checkpoint_N.gfc`; the gas files beside
/// them, `checkpoint_N.gas.gfc`, are not checkpoints of their own), if any.
pub fn latest(dir: &Path) -> Option<std::path::PathBuf> {
    std::fs::read_dir(dir)
        .ok()?
        .filter_map(|e| e.ok())
        .filter_map(|e| {
            let name = e.file_name().into_string().ok()?;
            let step: u64 = name
                .strip_prefix("checkpoint_")?
                .strip_suffix(".gfc")?
                .parse()
                .ok()?;
            Some((step, e.path()))
        })
        .max_by_key(|(step, _)| *step)
        .map(|(_, path)| path)
}

/// Reads a checkpoint: its header, and the state loaded into `dem` (built from the same case).
pub fn read(path: &Path) -> Result<(Header, Vec<u8>)> {
    let mut data = Vec::new();
    std::fs::File::open(path)
        .and_then(|mut f| f.read_to_end(&mut data))
        .map_err(|e| Error::input("--restart", path.display(), format!("cannot read it: {e}")))?;
    let mut inp = In {
        data: &data,
        at: 0,
        path: path.display().to_string(),
    };
    if data.len() < 8 || &data[..4] != MAGIC {
        return Err(inp.bad("wrong magic number"));
    }
    let version = u32::from_le_bytes(data[4..8].try_into().unwrap());
    if version != VERSION {
        return Err(inp.bad(&format!(
            "format version {version}, this granflow reads {VERSION}"
        )));
    }
    inp.at = 8;
    let header: Header =
        serde_json::from_slice(inp.bytes()?).map_err(|e| inp.bad(&e.to_string()))?;
    let rest = data[inp.at..].to_vec();
    Ok((header, rest))
}

/// Loads the arrays that follow the header into `dem`, replacing its state.
pub fn load_state(path: &Path, body: &[u8], header: &Header, dem: &mut Dem) -> Result<()> {
    let mut i = In {
        data: body,
        at: 0,
        path: path.display().to_string(),
    };
    let p = &mut dem.particles;
    p.id = i.u64s()?;
    p.position = i.vec3s()?;
    p.velocity = i.vec3s()?;
    p.omega = i.vec3s()?;
    p.force = i.vec3s()?;
    p.torque = i.vec3s()?;
    p.radius = i.f64s()?;
    p.mass = i.f64s()?;
    p.inertia = i.f64s()?;
    p.charge = i.f64s()?;
    p.species = i.u32s()?;
    p.update_inverses();
    dem.list.offsets = i.u32s()?;
    dem.list.neighbours = i.u32s()?;
    dem.list.shear = i.vec3s()?;
    dem.list.touching = i.bools()?;
    dem.list.reference = i.vec3s()?;
    dem.list.builds = header.list_builds;
    for wc in dem.wall_contacts.iter_mut() {
        wc.candidates = i.u32s()?;
        wc.shear = i.vec3s()?;
        wc.touching = i.bools()?;
    }
    dem.wall_force = i.vec3s()?;
    let n = dem.particles.len();
    let consistent = [
        dem.particles.position.len(),
        dem.particles.velocity.len(),
        dem.particles.radius.len(),
        dem.particles.species.len(),
    ]
    .iter()
    .all(|&l| l == n)
        && dem.list.rows_restored(n)
        && dem.wall_contacts.iter().all(|w| {
            w.shear.len() == w.candidates.len() && w.candidates.iter().all(|&c| (c as usize) < n)
        })
        && dem.wall_force.len() == dem.walls.len();
    if !consistent {
        return Err(i.bad("array lengths do not agree with each other or with the case's walls"));
    }
    dem.particles_changed();
    dem.time = header.time;
    dem.steps = header.steps;
    dem.stats.collisions = header.collisions;
    Ok(())
}

/// Writes a fluid checkpoint: the same header, then the given arrays (face velocities and
/// pressure, padded as the solver stores them).
pub fn write_arrays(path: &Path, header: &Header, arrays: &[&[f64]]) -> Result<()> {
    write_with(path, header, |o| {
        o.0.write_all(&(arrays.len() as u64).to_le_bytes())?;
        arrays.iter().try_for_each(|a| o.f64s(a))
    })
}

/// Reads the arrays of a fluid checkpoint body (after [`read`]).
pub fn read_arrays(path: &Path, body: &[u8]) -> Result<Vec<Vec<f64>>> {
    let mut i = In {
        data: body,
        at: 0,
        path: path.display().to_string(),
    };
    if body.len() < 8 {
        return Err(i.bad("truncated"));
    }
    let n = u64::from_le_bytes(body[..8].try_into().unwrap()) as usize;
    i.at = 8;
    if n > 16 {
        return Err(i.bad("not a fluid checkpoint"));
    }
    (0..n).map(|_| i.f64s()).collect()
}
