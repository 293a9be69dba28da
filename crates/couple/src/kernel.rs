//! Discrete delta functions of the Euler-Lagrange mapping: the interpolation weight a grid
//! value carries at a Lagrangian point, and the share of a point force each grid value
//! receives. A 3-D weight is the product of one 1-D weight per axis, D = phi(rx) phi(ry) phi(rz)
//! with r the distance in grid spacings; every kernel here sums to one over the grid and
//! reproduces linear functions (zeroth and first moment conditions, Peskin 2002), so the
//! mapping conserves force and torque.
//!
//! - [`Trilinear`]: the lecture's volume (area) weighting, phi(r) = 1 - |r| on |r| < 1;
//! - [`Roma3`]: Roma, Peskin & Berger (1999), three points, also satisfying sum phi^2 = 1/2:
//!   phi(r) = (1 + sqrt(1 - 3 r^2)) / 3 on |r| <= 1/2,
//!   phi(r) = (5 - 3|r| - sqrt(1 - 3 (1 - |r|)^2)) / 6 on 1/2 <= |r| <= 3/2
//!   (the kernel of Uhlmann 2005);
//! - [`Peskin4`]: Peskin (2002), four points, even-odd condition as well:
//!   phi(r) = (3 - 2|r| + sqrt(1 + 4|r| - 4 r^2)) / 8 on |r| <= 1,
//!   phi(r) = (5 - 2|r| - sqrt(-7 + 12|r| - 4 r^2)) / 8 on 1 <= |r| <= 2.

/// floor(x) for finite x of moderate size, without a library call (the x86-64 baseline has
/// no rounding instruction): the same value as `x.floor() as isize`.
#[inline(always)]
pub(crate) fn floor_index(x: f64) -> isize {
    let t = x as isize;
    if (t as f64) > x { t - 1 } else { t }
}

/// ceil(x) as [`floor_index`] gives floor(x): the same value as `x.ceil() as isize`.
#[inline(always)]
pub(crate) fn ceil_index(x: f64) -> isize {
    let t = x as isize;
    if (t as f64) < x { t + 1 } else { t }
}

/// A 1-D discrete delta function phi(r), r in grid spacings.
pub trait DeltaKernel: Copy + Send + Sync + 'static {
    /// the name in case files (`coupling.kernel`)
    const NAME: &'static str;
    /// support half-width in grid spacings: phi(r) = 0 for |r| >= HALF_WIDTH
    const HALF_WIDTH: f64;
    /// grid points per axis in a stencil (2 HALF_WIDTH)
    const POINTS: usize;
    fn weight(r: f64) -> f64;

    /// The stencil along one axis for a point at `s` (index units: grid value i sits at s = i):
    /// the first index and the POINTS weights, which sum to one.
    #[inline]
    fn stencil(s: f64) -> (isize, [f64; 4]) {
        let first = ceil_index(s - Self::HALF_WIDTH);
        let mut w = [0.0; 4];
        for (p, wp) in w.iter_mut().enumerate().take(Self::POINTS) {
            *wp = Self::weight((first + p as isize) as f64 - s);
        }
        (first, w)
    }

    /// The stencils of `L` points at once, lane by lane the values of
    /// [`DeltaKernel::stencil`] (the first index as a float): a kernel whose weights are
    /// plain arithmetic writes this as loops over lanes that compile to vector code (the
    /// stencils of moving markers are made every step). `ROUND`: the caller runs with
    /// SSE4.1 or later, where `f64::ceil` is one instruction (without it, a library call).
    #[inline(always)]
    fn stencil_lanes<const L: usize, const ROUND: bool>(s: &[f64; L]) -> ([f64; L], [[f64; L]; 4]) {
        let mut first = [0.0; L];
        let mut w = [[0.0; L]; 4];
        for l in 0..L {
            let (f, wl) = Self::stencil(s[l]);
            first[l] = f as f64;
            for (wp, v) in w.iter_mut().zip(wl) {
                wp[l] = v;
            }
        }
        (first, w)
    }
}

#[derive(Debug, Clone, Copy, Default)]
pub struct Trilinear;

impl DeltaKernel for Trilinear {
    const NAME: &'static str = "trilinear";
    const HALF_WIDTH: f64 = 1.0;
    const POINTS: usize = 2;
    #[inline]
    fn weight(r: f64) -> f64 {
        (1.0 - r.abs()).max(0.0)
    }
}

#[derive(Debug, Clone, Copy, Default)]
pub struct Roma3;

impl DeltaKernel for Roma3 {
    const NAME: &'static str = "roma3";
    const HALF_WIDTH: f64 = 1.5;
    const POINTS: usize = 3;
    #[inline]
    fn weight(r: f64) -> f64 {
        let r = r.abs();
        if r <= 0.5 {
            (1.0 + (1.0 - 3.0 * r * r).sqrt()) / 3.0
        } else if r <= 1.5 {
            let q = 1.0 - r;
            (5.0 - 3.0 * r - (1.0 - 3.0 * q * q).max(0.0).sqrt()) / 6.0
        } else {
            0.0
        }
    }

    /// The three weights from one square root: with t = r of the middle point (|t| <= 1/2),
    /// the outer points sit at |r| = 1 - t and 1 + t, where 1 - |r| = t and -t, so all
    /// three weights share sqrt(1 - 3 t^2) (the stencils of moving markers are made every
    /// step).
    #[inline]
    fn stencil(s: f64) -> (isize, [f64; 4]) {
        let first = ceil_index(s - Self::HALF_WIDTH);
        let t = (first + 1) as f64 - s;
        let root = (1.0 - 3.0 * t * t).max(0.0).sqrt();
        // (5 - 3 |r| - root) / 6 at |r| = 1 -+ t, and (1 + root) / 3, by products (the
        // divider is what the stencils of moving markers wait for)
        const SIXTH: f64 = 1.0 / 6.0;
        const THIRD: f64 = 1.0 / 3.0;
        (
            first,
            [
                (2.0 + 3.0 * t - root) * SIXTH,
                (1.0 + root) * THIRD,
                (2.0 - 3.0 * t - root) * SIXTH,
                0.0,
            ],
        )
    }

    /// [`Roma3::stencil`] lane by lane, the same operations (the same bits: `first + 1`
    /// is exact either as an integer or as a float), with no conversion to an integer.
    #[inline(always)]
    fn stencil_lanes<const L: usize, const ROUND: bool>(s: &[f64; L]) -> ([f64; L], [[f64; L]; 4]) {
        const SIXTH: f64 = 1.0 / 6.0;
        const THIRD: f64 = 1.0 / 3.0;
        let mut first = [0.0; L];
        let mut w = [[0.0; L]; 4];
        for l in 0..L {
            let f = if ROUND {
                (s[l] - Self::HALF_WIDTH).ceil()
            } else {
                ceil_index(s[l] - Self::HALF_WIDTH) as f64
            };
            let t = (f + 1.0) - s[l];
            let root = (1.0 - 3.0 * t * t).max(0.0).sqrt();
            first[l] = f;
            w[0][l] = (2.0 + 3.0 * t - root) * SIXTH;
            w[1][l] = (1.0 + root) * THIRD;
            w[2][l] = (2.0 - 3.0 * t - root) * SIXTH;
        }
        (first, w)
    }
}

#[derive(Debug, Clone, Copy, Default)]
pub struct Peskin4;

impl DeltaKernel for Peskin4 {
    const NAME: &'static str = "peskin4";
    const HALF_WIDTH: f64 = 2.0;
    const POINTS: usize = 4;
    #[inline]
    fn weight(r: f64) -> f64 {
        let r = r.abs();
        if r <= 1.0 {
            (3.0 - 2.0 * r + (1.0 + 4.0 * r - 4.0 * r * r).sqrt()) / 8.0
        } else if r <= 2.0 {
            (5.0 - 2.0 * r - (-7.0 + 12.0 * r - 4.0 * r * r).max(0.0).sqrt()) / 8.0
        } else {
            0.0
        }
    }
}

/// The kernels by name, for case files.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum KernelKind {
    Trilinear,
    Roma3,
    Peskin4,
}

impl KernelKind {
    pub const NAMES: [&'static str; 3] = [Trilinear::NAME, Roma3::NAME, Peskin4::NAME];

    pub fn from_name(name: &str) -> Option<KernelKind> {
        match name {
            "trilinear" | "volume" => Some(KernelKind::Trilinear),
            "roma3" | "roma" => Some(KernelKind::Roma3),
            "peskin4" | "peskin" => Some(KernelKind::Peskin4),
            _ => None,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            KernelKind::Trilinear => Trilinear::NAME,
            KernelKind::Roma3 => Roma3::NAME,
            KernelKind::Peskin4 => Peskin4::NAME,
        }
    }

    /// support half-width in grid spacings
    pub fn half_width(self) -> f64 {
        match self {
            KernelKind::Trilinear => Trilinear::HALF_WIDTH,
            KernelKind::Roma3 => Roma3::HALF_WIDTH,
            KernelKind::Peskin4 => Peskin4::HALF_WIDTH,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn moments<K: DeltaKernel>() {
        // zeroth and first moments exact (Peskin 2002, eqs. 6.6-6.7) at any offset
        for t in 0..200 {
            let s = 3.0 + t as f64 * 0.005 + 0.0001;
            let (first, w) = K::stencil(s);
            let sum: f64 = w[..K::POINTS].iter().sum();
            let m1: f64 = (0..K::POINTS)
                .map(|p| w[p] * ((first + p as isize) as f64 - s))
                .sum();
            assert!((sum - 1.0).abs() < 1e-14, "{} sum {sum} at {s}", K::NAME);
            assert!(m1.abs() < 1e-14, "{} first moment {m1} at {s}", K::NAME);
            assert!(w[..K::POINTS].iter().all(|&x| x >= 0.0));
            // nothing of the kernel is outside the stencil
            assert_eq!(K::weight((first - 1) as f64 - s), 0.0);
            assert_eq!(K::weight((first + K::POINTS as isize) as f64 - s), 0.0);
        }
    }

    #[test]
    fn kernels_sum_to_one_and_reproduce_linear_functions() {
        moments::<Trilinear>();
        moments::<Roma3>();
        moments::<Peskin4>();
    }

    #[test]
    fn the_roma_stencil_from_one_root_equals_the_kernel_point_by_point() {
        // Roma3::stencil shares one square root among its three weights; the weights must
        // be phi(r) of Roma, Peskin & Berger (1999) at each point (to round-off), and the
        // first index the lowest point inside the support, also at the support's edges
        for t in 0..=4000 {
            let s = -3.0 + t as f64 * 0.0025;
            let (first, w) = Roma3::stencil(s);
            assert!(
                (first as f64 - s) >= -1.5 && (first as f64 - s) < -0.5,
                "first {first} at {s}"
            );
            for (p, &wp) in w.iter().enumerate().take(3) {
                let exact = Roma3::weight((first + p as isize) as f64 - s);
                assert!(
                    (wp - exact).abs() < 1e-15,
                    "point {p} at {s}: {wp} against {exact}"
                );
            }
            assert_eq!(w[3], 0.0);
        }
    }

    fn lanes_give_the_bits_of_one_by_one<K: DeltaKernel>() {
        // stencil_lanes must return exactly DeltaKernel::stencil's first index and weights
        // (the moving-marker stencils rely on it for the bits of the reference passes)
        let mut s = [0.0; 8];
        for t in 0..1000 {
            for (l, sl) in s.iter_mut().enumerate() {
                *sl = -3.1 + (t * 8 + l) as f64 * 0.001_234_567;
            }
            let round = K::stencil_lanes::<8, true>(&s);
            let plain = K::stencil_lanes::<8, false>(&s);
            for (l, &sl) in s.iter().enumerate() {
                let (first, w) = K::stencil(sl);
                for (f, ws) in [&round, &plain] {
                    assert_eq!(f[l], first as f64, "{} first at {sl}", K::NAME);
                    for p in 0..4 {
                        assert_eq!(
                            ws[p][l].to_bits(),
                            w[p].to_bits(),
                            "{} point {p} at {sl}",
                            K::NAME
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn stencils_in_lanes_give_the_bits_of_stencils_one_by_one() {
        lanes_give_the_bits_of_one_by_one::<Trilinear>();
        lanes_give_the_bits_of_one_by_one::<Roma3>();
        lanes_give_the_bits_of_one_by_one::<Peskin4>();
    }

    #[test]
    fn roma_and_peskin_square_sums() {
        // Roma et al. 1999: sum phi^2 = 1/2; Peskin 2002 four-point: sum phi^2 = 3/8
        for t in 0..50 {
            let s = 7.0 + t as f64 * 0.02;
            let (_, w) = Roma3::stencil(s);
            let q: f64 = w[..3].iter().map(|x| x * x).sum();
            assert!((q - 0.5).abs() < 1e-13, "roma {q}");
            let (_, w) = Peskin4::stencil(s);
            let q: f64 = w.iter().map(|x| x * x).sum();
            assert!((q - 3.0 / 8.0).abs() < 1e-13, "peskin {q}");
        }
    }
}
