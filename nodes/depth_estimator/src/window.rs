//! Sliding-window box sums at a strided output grid: the O(1)-per-pixel core of the windowed
//! least-squares fit. `box_sums_reference` is the plain oracle; `box_sums` is the fast path
//! (running column sums, row-contiguous loops the compiler vectorizes) tested against it.

/// Accumulator precision of the fast path.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Precision {
    /// f32 planes and column sums (column sums rebuilt every few output rows to bound drift)
    F32,
    /// f64 planes and column sums
    F64,
}

/// Output grid: one window of `window × window` pixels per `stride × stride` block, centred on the
/// block and clamped inside the image.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Grid {
    /// plane width, pixels
    pub width: usize,
    /// plane height, pixels
    pub height: usize,
    /// window side, pixels
    pub window: usize,
    /// block side, pixels
    pub stride: usize,
}

impl Grid {
    /// A grid; `window` is clamped to the plane size and `stride` to ≥ 1.
    pub fn new(width: usize, height: usize, window: usize, stride: usize) -> Self {
        let window = window.clamp(1, width.min(height).max(1));
        Self { width, height, window, stride: stride.max(1) }
    }
    /// Output columns.
    pub fn cols(&self) -> usize {
        self.width.div_ceil(self.stride)
    }
    /// Output rows.
    pub fn rows(&self) -> usize {
        self.height.div_ceil(self.stride)
    }
    /// Number of output cells.
    pub fn cells(&self) -> usize {
        self.cols() * self.rows()
    }
    fn start(&self, i: usize, extent: usize) -> usize {
        let centre = i * self.stride + self.stride / 2;
        centre.saturating_sub(self.window / 2).min(extent - self.window)
    }
    /// First column of the window of output column `i`.
    pub fn x0(&self, i: usize) -> usize {
        self.start(i, self.width)
    }
    /// First row of the window of output row `j`.
    pub fn y0(&self, j: usize) -> usize {
        self.start(j, self.height)
    }
    /// NIR pixels in the stride block of `cell` (blocks at the right and bottom edge are clipped).
    pub fn block_pixels(&self, cell: usize) -> usize {
        self.block_pixels_at(cell % self.cols(), cell / self.cols())
    }
    /// [`Grid::block_pixels`] of the cell in column `i`, row `j`.
    pub fn block_pixels_at(&self, i: usize, j: usize) -> usize {
        let bw = (self.width - i * self.stride).min(self.stride);
        let bh = (self.height - j * self.stride).min(self.stride);
        bw * bh
    }
    /// Centre of the window of cell (i, j) in pixel coordinates (pixel centres at +0.5).
    pub fn centre(&self, i: usize, j: usize) -> (f64, f64) {
        let h = self.window as f64 / 2.0;
        (self.x0(i) as f64 + h, self.y0(j) as f64 + h)
    }
}

/// Plain oracle: `out[cell * m + c]` = sum of plane `c` over the window of `cell`.
pub fn box_sums_reference(planes: &[&[f64]], grid: &Grid, out: &mut [f64]) {
    let m = planes.len();
    assert_eq!(out.len(), grid.cells() * m, "output size");
    for p in planes {
        assert_eq!(p.len(), grid.width * grid.height, "plane size");
    }
    for j in 0..grid.rows() {
        for i in 0..grid.cols() {
            let (x0, y0) = (grid.x0(i), grid.y0(j));
            for (c, p) in planes.iter().enumerate() {
                let mut s = 0.0;
                for y in y0..y0 + grid.window {
                    for x in x0..x0 + grid.window {
                        s += p[y * grid.width + x];
                    }
                }
                out[(j * grid.cols() + i) * m + c] = s;
            }
        }
    }
}

/// Float types the fast path runs in.
pub trait Sample: Copy + Default + std::ops::AddAssign + std::ops::SubAssign + Send + Sync {
    /// widen
    fn to_f64(self) -> f64;
}
impl Sample for f32 {
    fn to_f64(self) -> f64 {
        f64::from(self)
    }
}
impl Sample for f64 {
    fn to_f64(self) -> f64 {
        self
    }
}

/// f32 running sums are rebuilt from scratch this often (output rows) so rounding cannot drift.
const F32_REBUILD_ROWS: usize = 8;

/// Fast path: same result as [`box_sums_reference`] (to rounding) for planes of `T`.
pub fn box_sums<T: Sample>(planes: &[&[T]], grid: &Grid, out: &mut [f64]) {
    let m = planes.len();
    let (w, n) = (grid.width, grid.window);
    assert_eq!(out.len(), grid.cells() * m, "output size");
    for p in planes {
        assert_eq!(p.len(), w * grid.height, "plane size");
    }
    let rebuild_every = if std::mem::size_of::<T>() == 4 { F32_REBUILD_ROWS } else { usize::MAX };
    let mut cols: Vec<Vec<T>> = vec![vec![T::default(); w]; m];
    let mut prev_y0: Option<usize> = None;
    for j in 0..grid.rows() {
        let y0 = grid.y0(j);
        let rebuild = match prev_y0 {
            None => true,
            Some(p) => y0 - p >= n || j % rebuild_every == 0,
        };
        for (acc, plane) in cols.iter_mut().zip(planes) {
            if rebuild {
                acc.iter_mut().for_each(|a| *a = T::default());
                for y in y0..y0 + n {
                    add_row(acc, &plane[y * w..][..w]);
                }
            } else if let Some(p) = prev_y0 {
                for y in p..y0 {
                    sub_row(acc, &plane[y * w..][..w]);
                    add_row(acc, &plane[(y + n) * w..][..w]);
                }
            }
        }
        prev_y0 = Some(y0);
        // Horizontal pass in f64: it runs once per output cell, not per pixel.
        let row_out = &mut out[j * grid.cols() * m..][..grid.cols() * m];
        for (c, acc) in cols.iter().enumerate() {
            let mut s = 0.0f64;
            let mut prev_x0: Option<usize> = None;
            for i in 0..grid.cols() {
                let x0 = grid.x0(i);
                match prev_x0 {
                    Some(p) if x0 - p < n => {
                        for x in p..x0 {
                            s += acc[x + n].to_f64() - acc[x].to_f64();
                        }
                    }
                    _ => s = acc[x0..x0 + n].iter().map(|v| v.to_f64()).sum(),
                }
                prev_x0 = Some(x0);
                row_out[i * m + c] = s;
            }
        }
    }
}

#[inline]
fn add_row<T: Sample>(acc: &mut [T], row: &[T]) {
    for (a, r) in acc.iter_mut().zip(row) {
        *a += *r;
    }
}

#[inline]
fn sub_row<T: Sample>(acc: &mut [T], row: &[T]) {
    for (a, r) in acc.iter_mut().zip(row) {
        *a -= *r;
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use proptest::prelude::*;

    fn planes(w: usize, h: usize, seed: u64) -> Vec<Vec<f64>> {
        let mut s = seed | 1;
        (0..3)
            .map(|_| {
                (0..w * h)
                    .map(|_| {
                        s ^= s << 13;
                        s ^= s >> 7;
                        s ^= s << 17;
                        (s % 4096) as f64
                    })
                    .collect()
            })
            .collect()
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]
        #[test]
        fn fast_matches_reference(w in 1usize..70, h in 1usize..50, win in 1usize..40, stride in 1usize..9, seed in any::<u64>()) {
            let g = Grid::new(w, h, win, stride);
            let p = planes(w, h, seed);
            let refs: Vec<&[f64]> = p.iter().map(|x| x.as_slice()).collect();
            let mut a = vec![0.0; g.cells() * 3];
            let mut b = vec![0.0; g.cells() * 3];
            box_sums_reference(&refs, &g, &mut a);
            box_sums(&refs, &g, &mut b);
            prop_assert_eq!(&a, &b); // integers below 2^53: exact in f64
            let p32: Vec<Vec<f32>> = p.iter().map(|x| x.iter().map(|&v| v as f32).collect()).collect();
            let r32: Vec<&[f32]> = p32.iter().map(|x| x.as_slice()).collect();
            let mut c = vec![0.0; g.cells() * 3];
            box_sums(&r32, &g, &mut c);
            for (x, y) in a.iter().zip(&c) {
                // f32 column sums of ≤ 40 values < 4096 are exact integers below 2^24
                prop_assert!((x - y).abs() <= 1e-6 * x.abs().max(1.0), "{} vs {}", x, y);
            }
        }
    }
}
