//! Bubble statistics of a fluidized bed from its gas grid.
//!
//! A bubble is a face-connected set of gas cells whose void fraction exceeds a threshold
//! (0.8 by default, the usual choice in CFD-DEM and two-fluid studies of bubbling beds, e.g.
//! Kuipers et al. 1992, Chem. Eng. Sci. 47; Hoomans et al. 1996), wrapping across periodic
//! faces; the set connected to the cell layer at the outlet is the freeboard, not a bubble.
//! Each bubble's size is its equivalent diameter: in a pseudo-2-D bed (the thinnest axis at
//! most a quarter of the widest across the flow) the diameter of the circle of its area in
//! the front plane, d_b = sqrt(4 V_b / (pi D)) with D the bed depth, otherwise of the sphere
//! of its volume, d_b = (6 V_b / pi)^(1/3).
//!
//! Successive samples are matched by overlap: a bubble's predecessor is the earlier bubble
//! it shares most cells with. A bubble without one has formed; an earlier bubble that
//! shares no cell with any bubble now has burst if its cells joined the freeboard (it
//! reached the surface), else collapsed. A matched bubble's centroid displacement along the
//! flow per time is its rise velocity.

use granflow_fluid::Grid;
use serde::{Deserialize, Serialize};

/// A bubble of one sample.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Bubble {
    /// m^3
    pub volume: f64,
    /// equivalent diameter (see the module comment), m
    pub diameter: f64,
    /// centroid height above the distributor, m
    pub height: f64,
}

/// The bubbles of successive samples, and statistics over them.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct BubbleTracker {
    /// void fraction above which a cell is bubble or freeboard
    pub threshold: f64,
    /// the last sample's label per cell: 0 dense, `FREEBOARD`, else bubble index + 1
    labels: Vec<u32>,
    bubbles: Vec<Bubble>,
    time: Option<f64>,
    /// samples taken
    pub samples: u64,
    /// sum over samples of the number of bubbles
    pub count_sum: u64,
    /// sum over samples and bubbles of the equivalent diameter, m
    pub diameter_sum: f64,
    /// bubbles that appeared without a predecessor
    pub formed: u64,
    /// bubbles that joined the freeboard
    pub burst: u64,
    /// bubbles that fell below the threshold inside the bed
    pub collapsed: u64,
    /// sum over matched bubbles of the rise velocity, m/s, and their number
    pub rise_sum: f64,
    pub rise_count: u64,
}

const FREEBOARD: u32 = u32::MAX;

impl BubbleTracker {
    pub fn new(threshold: f64) -> BubbleTracker {
        BubbleTracker {
            threshold,
            ..Default::default()
        }
    }

    /// Takes a sample: `eps` the void fraction per cell (x fastest), `periodic` per axis,
    /// the flow along axis `up` from the side `bottom` (0: low, 1: high), at time `t` (s).
    pub fn sample(
        &mut self,
        eps: &[f64],
        grid: &Grid,
        periodic: [bool; 3],
        up: usize,
        bottom: usize,
        t: f64,
    ) {
        let (labels, bubbles) = label(eps, grid, periodic, up, bottom, self.threshold);
        if self.labels.len() == labels.len() {
            let dt = self.time.map_or(0.0, |t0| t - t0);
            // one pass over the cells: the (new, old) bubble pairs sharing a cell, and the old
            // bubbles whose cells joined the freeboard
            let is_bubble = |l: u32| l != 0 && l != FREEBOARD;
            let mut pairs = Vec::new();
            let mut successor = vec![false; self.bubbles.len()];
            let mut into_freeboard = vec![false; self.bubbles.len()];
            for (&new, &old) in labels.iter().zip(&self.labels) {
                if !is_bubble(old) {
                    continue;
                }
                if is_bubble(new) {
                    pairs.push((new - 1, old - 1));
                    successor[old as usize - 1] = true;
                } else if new == FREEBOARD {
                    into_freeboard[old as usize - 1] = true;
                }
            }
            // per new bubble, its predecessor: the old one it shares most cells with (the
            // lowest index on a tie)
            pairs.sort_unstable();
            let mut predecessor: Vec<Option<(usize, u32)>> = vec![None; bubbles.len()];
            for run in pairs.chunk_by(|a, b| a == b) {
                let (j, i) = (run[0].0 as usize, run[0].1);
                let shared = run.len();
                if predecessor[j].is_none_or(|(best, _)| shared > best) {
                    predecessor[j] = Some((shared, i));
                }
            }
            for (bubble, p) in bubbles.iter().zip(&predecessor) {
                match p {
                    Some((_, i)) => {
                        if dt > 0.0 {
                            let h0 = self.bubbles[*i as usize].height;
                            self.rise_sum += (bubble.height - h0) / dt;
                            self.rise_count += 1;
                        }
                    }
                    None => self.formed += 1,
                }
            }
            for i in 0..self.bubbles.len() {
                if !successor[i] {
                    if into_freeboard[i] {
                        self.burst += 1;
                    } else {
                        self.collapsed += 1;
                    }
                }
            }
        } else {
            // the first sample: its bubbles count as formed
            self.formed += bubbles.len() as u64;
        }
        self.samples += 1;
        self.count_sum += bubbles.len() as u64;
        self.diameter_sum += bubbles.iter().fold(0.0, |s, b| s + b.diameter);
        self.labels = labels;
        self.bubbles = bubbles;
        self.time = Some(t);
    }

    /// The last sample's bubbles.
    pub fn current(&self) -> &[Bubble] {
        &self.bubbles
    }

    /// Mean number of bubbles per sample.
    pub fn mean_count(&self) -> f64 {
        self.count_sum as f64 / self.samples.max(1) as f64
    }

    /// Mean equivalent diameter over all bubbles of all samples, m (0 without bubbles).
    pub fn mean_diameter(&self) -> f64 {
        self.diameter_sum / self.count_sum.max(1) as f64
    }

    /// Mean rise velocity of the matched bubbles, m/s (0 without any).
    pub fn mean_rise_velocity(&self) -> f64 {
        self.rise_sum / self.rise_count.max(1) as f64
    }
}

/// Labels the cells (0 dense, `FREEBOARD`, bubble index + 1) and measures the bubbles.
fn label(
    eps: &[f64],
    grid: &Grid,
    periodic: [bool; 3],
    up: usize,
    bottom: usize,
    threshold: f64,
) -> (Vec<u32>, Vec<Bubble>) {
    let n = grid.cells;
    let len = n[0] * n[1] * n[2];
    let stride = [1, n[0], n[0] * n[1]];
    let coords = |c: usize| [c % n[0], (c / n[0]) % n[1], c / (n[0] * n[1])];
    let top = if bottom == 0 { n[up] - 1 } else { 0 };
    let cell_volume = grid.spacing[0] * grid.spacing[1] * grid.spacing[2];
    let others: Vec<usize> = (0..3).filter(|&a| a != up).collect();
    let extent = |a: usize| grid.spacing[a] * n[a] as f64;
    let (wide, thin) = if extent(others[0]) >= extent(others[1]) {
        (others[0], others[1])
    } else {
        (others[1], others[0])
    };
    let pseudo_2d = extent(thin) <= 0.25 * extent(wide);
    let floor = if bottom == 0 {
        grid.origin[up]
    } else {
        grid.origin[up] + extent(up)
    };
    let mut labels = vec![0u32; len];
    let mut visited = vec![false; len];
    let mut bubbles = Vec::new();
    let mut stack = Vec::new();
    let mut members = Vec::new();
    for seed in 0..len {
        if visited[seed] || eps[seed] <= threshold {
            continue;
        }
        // flood fill the component of `seed`
        visited[seed] = true;
        stack.push(seed);
        members.clear();
        let mut freeboard = false;
        while let Some(c) = stack.pop() {
            members.push(c);
            let x = coords(c);
            freeboard |= x[up] == top;
            for a in 0..3 {
                if n[a] == 1 {
                    continue;
                }
                for step in [-1isize, 1] {
                    let xa = x[a] as isize + step;
                    let next = if xa < 0 {
                        if !periodic[a] {
                            continue;
                        }
                        c + (n[a] - 1) * stride[a]
                    } else if xa as usize >= n[a] {
                        if !periodic[a] {
                            continue;
                        }
                        c - (n[a] - 1) * stride[a]
                    } else if step < 0 {
                        c - stride[a]
                    } else {
                        c + stride[a]
                    };
                    if !visited[next] && eps[next] > threshold {
                        visited[next] = true;
                        stack.push(next);
                    }
                }
            }
        }
        if freeboard {
            for &c in &members {
                labels[c] = FREEBOARD;
            }
            continue;
        }
        let volume = members.len() as f64 * cell_volume;
        let height = members
            .iter()
            .map(|&c| {
                ((coords(c)[up] as f64 + 0.5) * grid.spacing[up] + grid.origin[up] - floor).abs()
            })
            .sum::<f64>()
            / members.len() as f64;
        let diameter = if pseudo_2d {
            (4.0 * volume / (std::f64::consts::PI * extent(thin))).sqrt()
        } else {
            (6.0 * volume / std::f64::consts::PI).cbrt()
        };
        bubbles.push(Bubble {
            volume,
            diameter,
            height,
        });
        let id = bubbles.len() as u32;
        for &c in &members {
            labels[c] = id;
        }
    }
    (labels, bubbles)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A pseudo-2-D bed: 2 x 30 x 60 cells of 5 mm, dense (0.4) below 0.2 m, freeboard
    /// (1.0) above, with a disc-shaped void (0.95) of radius `r` centred at height `z`
    /// across x = 75 mm (+ `shift`), through the whole depth.
    fn bed(r: f64, z: f64, shift: f64) -> (Vec<f64>, Grid) {
        let grid = Grid::new(&[2, 30, 60], [0.0; 3], [0.01, 0.15, 0.3]).expect("grid");
        let mut eps = vec![0.0; 2 * 30 * 60];
        for k in 0..60 {
            for j in 0..30 {
                for i in 0..2 {
                    let (y, h) = ((j as f64 + 0.5) * 0.005, (k as f64 + 0.5) * 0.005);
                    let dy = (y - 0.075 - shift).rem_euclid(0.15);
                    let dy = dy.min(0.15 - dy);
                    eps[i + 2 * (j + 30 * k)] = if h > 0.2 {
                        1.0
                    } else if dy * dy + (h - z).powi(2) < r * r {
                        0.95
                    } else {
                        0.4
                    };
                }
            }
        }
        (eps, grid)
    }

    #[test]
    fn a_void_in_the_bed_is_one_bubble_of_its_area_s_diameter() {
        let (eps, grid) = bed(0.02, 0.1, 0.0);
        let mut t = BubbleTracker::new(0.8);
        t.sample(&eps, &grid, [true, true, false], 2, 0, 0.0);
        let b = t.current().to_vec();
        assert_eq!(b.len(), 1, "{b:?}");
        // the disc of radius 20 mm covers cells of 5 mm whose centres lie inside it: its
        // area within a cell's share of the exact pi r^2, so d_b within 5 % of 40 mm
        assert!(
            (b[0].diameter / 0.04 - 1.0).abs() < 0.05,
            "{}",
            b[0].diameter
        );
        assert!((b[0].height - 0.1).abs() < 1e-9, "{}", b[0].height);
        // across the periodic side the void is still one bubble, of the same size
        let (eps, grid) = bed(0.02, 0.1, 0.075);
        let mut t2 = BubbleTracker::new(0.8);
        t2.sample(&eps, &grid, [true, true, false], 2, 0, 0.0);
        let b2 = t2.current().to_vec();
        assert_eq!(b2.len(), 1, "{b2:?}");
        assert_eq!(b2[0].volume, b[0].volume);
        // a wall instead cuts it in two
        let mut t3 = BubbleTracker::new(0.8);
        t3.sample(&eps, &grid, [true, false, false], 2, 0, 0.0);
        assert_eq!(t3.current().len(), 2);
    }

    #[test]
    fn a_rising_bubble_is_tracked_until_it_bursts() {
        // the void rises at 0.5 m/s, sampled every 2 ms, until it reaches the surface
        let mut t = BubbleTracker::new(0.8);
        let mut time = 0.0;
        let mut z = 0.05;
        while z < 0.24 {
            let (eps, grid) = bed(0.015, z, 0.0);
            t.sample(&eps, &grid, [true, true, false], 2, 0, time);
            time += 0.002;
            z += 0.5 * 0.002;
        }
        assert_eq!(t.formed, 1);
        assert_eq!(t.burst, 1);
        assert_eq!(t.collapsed, 0);
        // the centroid moves by whole cells: over the track its mean speed is the rise
        // velocity within the last partial cell's share (5 mm over about 0.15 m)
        assert!(
            (t.mean_rise_velocity() / 0.5 - 1.0).abs() < 0.05,
            "{}",
            t.mean_rise_velocity()
        );
        assert!(
            (t.mean_diameter() / 0.03 - 1.0).abs() < 0.1,
            "{}",
            t.mean_diameter()
        );
    }
}
