//! The fused window-sum kernel of single-shot estimation: one pass over the raw mosaic bytes that
//! multiplies each NIR sample by the quantized basis planes, keeps running column sums, and hands
//! over the window sums of one output row at a time. [`window_sums_reference`] is its scalar
//! oracle (a plain f64 loop over every window).
//!
//! Why it is shaped like this: per frame the estimator may touch each byte of the frame and of
//! the basis once (the bandwidth floor), so the products are never stored as planes, the basis is
//! stored as i16 (half the bytes of f32), the integer channels (Σ I, Σ I², saturated count) run in
//! exact wrapping integer arithmetic, and every row is read and multiplied exactly once (running
//! prefix sums over rows, differenced per window).

use crate::mosaic::RawMosaic;
use crate::window::Grid;

/// A basis plane stored as i16 with one scale: value = q · scale.
#[derive(Debug, Clone, PartialEq)]
pub struct QuantPlane {
    /// quantized values, row-major
    pub q: Vec<i16>,
    /// value of one quantum
    pub scale: f64,
}

impl QuantPlane {
    /// Quantize `values` to i16 on a symmetric scale that just holds the largest magnitude. The
    /// rounding (≤ 1.5e-5 of the largest value) makes this a slightly different basis, not an
    /// error: the Gram matrices are built from the quantized values, so the fit stays exact for
    /// it, and the mismatch to the true pattern is far below one noise standard deviation.
    pub fn new(values: &[f64]) -> Self {
        let max = values.iter().fold(0.0f64, |m, v| if v.is_finite() { m.max(v.abs()) } else { m });
        let scale = if max > 0.0 { max / f64::from(i16::MAX) } else { 1.0 };
        let q = values
            .iter()
            .map(|&v| if v.is_finite() { (v / scale).round().clamp(-32767.0, 32767.0) as i16 } else { 0 })
            .collect();
        Self { q, scale }
    }

    /// Dequantized value at index `i`.
    pub fn value(&self, i: usize) -> f64 {
        f64::from(self.q[i]) * self.scale
    }
}

/// The functions the kernel sums the NIR samples against.
///
/// Channel order of the sums of one window: Σ I·B_k for each plane k, then (with `moments`)
/// Σ I·B_0·x̂ and Σ I·B_0·ŷ, then Σ I, Σ I², and the count of samples at the ADC maximum. x̂, ŷ are
/// the centred pixel coordinates of [`centred`].
#[derive(Debug, Clone, Copy)]
pub struct KernelBasis<'a> {
    /// per-pixel basis planes, `grid.width × grid.height` each
    pub planes: &'a [QuantPlane],
    /// add the two first-moment channels of plane 0 (the gradient terms of the fit)
    pub moments: bool,
}

impl KernelBasis<'_> {
    /// Number of channels per window.
    pub fn channels(&self) -> usize {
        self.unknowns() + 3
    }
    /// Number of fitted basis functions (planes plus moments).
    pub fn unknowns(&self) -> usize {
        self.planes.len() + if self.moments { 2 } else { 0 }
    }
}

/// Centred normalized coordinate of pixel `i` of `n`: (i + 0.5)/n − 0.5.
pub fn centred(i: usize, n: usize) -> f64 {
    (i as f64 + 0.5) / n as f64 - 0.5
}

/// Accumulator types of the product channels.
pub trait Accum:
    Lane
    + std::ops::AddAssign
    + std::ops::SubAssign
    + std::ops::Add<Output = Self>
    + std::ops::Sub<Output = Self>
    + std::ops::Mul<Output = Self>
    + From<u16>
    + From<i16>
    + Into<f64>
{
    /// narrow from f64
    fn from_f64(v: f64) -> Self;
}
impl Accum for f32 {
    #[inline(always)]
    fn from_f64(v: f64) -> Self {
        v as f32
    }
}
impl Accum for f64 {
    #[inline(always)]
    fn from_f64(v: f64) -> Self {
        v
    }
}

/// Most channels a window can have (5 unknowns + 3).
pub const MAX_CHANNELS: usize = 8;

/// Shortest epoch of the product prefix sums, rows (see [`Prefix`]): f32 sums of 64 rows of
/// 12-bit samples round at ~0.03 DN, against a shot noise of ~30 DN per sample. (The unit tests'
/// frames are a few tens of rows: they use 8, so their windows cross epochs too.)
const MIN_EPOCH_ROWS: usize = if cfg!(test) { 8 } else { 64 };

/// Integer column sums (exact, wrapping: differences of two prefix sums are exact whatever the
/// wrap in between). `Q` holds the sums of squares.
#[derive(Clone)]
struct IntSums<Q> {
    sum_i: Vec<u32>,
    sum_ii: Vec<Q>,
    saturated: Vec<u32>,
    /// rows with a saturated sample: where there are none, the saturated counts are all zero
    /// and are neither added up nor differenced (the common case)
    saturated_rows: usize,
}

impl<Q: Square> IntSums<Q> {
    fn zeros(w: usize) -> Self {
        Self { sum_i: vec![0; w], sum_ii: vec![Q::default(); w], saturated: vec![0; w], saturated_rows: 0 }
    }
}

/// The type of the Σ I² prefix sums. u32 when the true sum of squares of a window's column fits
/// it (12-bit samples and windows up to 255 rows): then the differences of the wrapping prefix
/// sums are exact, with half the bytes and twice the lanes of u64. (Adding is [`Lane::add`],
/// wrapping.)
trait Square: Lane + Send {
    /// the largest sum of squares the type holds exactly
    const MAX: u64;
    fn square(i: u16) -> Self;
    fn wrapping_sub(self, o: Self) -> Self;
    fn to_u64(self) -> u64;
}
macro_rules! square_impl {
    ($($t:ty),*) => {$(
        impl Square for $t {
            const MAX: u64 = <$t>::MAX as u64;
            #[inline(always)]
            fn square(i: u16) -> Self {
                <$t>::from(i).wrapping_mul(<$t>::from(i))
            }
            #[inline(always)]
            fn wrapping_sub(self, o: Self) -> Self {
                <$t>::wrapping_sub(self, o)
            }
            #[inline(always)]
            fn to_u64(self) -> u64 {
                u64::from(self)
            }
        }
    )*};
}
square_impl!(u32, u64);

/// Prefix column sums of every channel over the rows read so far.
///
/// The product channels restart at every epoch of `epoch_rows` rows (at least a window), so
/// they stay small enough for the accumulator type: a window then spans at most two epochs, and
/// its column sums are the sums now minus those at its start, plus, when an epoch ended in
/// between, that epoch's final sums. So no f64 prefix, and no widening, is needed.
struct Prefix<T, Q> {
    /// sums since the start of the current epoch, per product channel (Σ I·B_k per plane, then
    /// Σ I·B_0·ŷ with moments)
    epoch_sums: Vec<Vec<T>>,
    /// the final sums of the previous epoch
    last_epoch: Vec<Vec<T>>,
    epoch: usize,
    rows_in_epoch: usize,
    epoch_rows: usize,
    ints: IntSums<Q>,
}

/// The prefix sums at one row: the products within their epoch.
struct Snapshot<T, Q> {
    epoch: usize,
    products: Vec<Vec<T>>,
    ints: IntSums<Q>,
}

impl<T: Accum, Q: Square> Prefix<T, Q> {
    /// Prefix sums over rows of `w` columns for windows of up to `window` rows.
    fn new(w: usize, n_products: usize, window: usize) -> Self {
        Self {
            epoch_sums: vec![vec![T::default(); w]; n_products],
            last_epoch: vec![vec![T::default(); w]; n_products],
            epoch: 0,
            rows_in_epoch: 0,
            epoch_rows: window.max(MIN_EPOCH_ROWS),
            ints: IntSums::zeros(w),
        }
    }

    avx2_twin! {
        /// Read the columns `x_lo..` of NIR row `v` of `raw` (into `row`, and as `row_t`; as many
        /// as the prefix has) and add them.
        fn add_row, add_row_avx2 => add_row_any(&mut self, raw: &RawMosaic, basis: &KernelBasis, v: usize,
            x_lo: usize, row: &mut [u16], row_t: &mut [T], y_hat: T, max: u16)
    }

    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    fn add_row_any(
        &mut self,
        raw: &RawMosaic,
        basis: &KernelBasis,
        v: usize,
        x_lo: usize,
        row: &mut [u16],
        row_t: &mut [T],
        y_hat: T,
        max: u16,
    ) {
        // (samples above the bit depth's maximum arrive as the maximum: saturated, and unable
        // to overflow the exact sums of squares)
        raw.nir_span_into(v, x_lo, row);
        for (t, &s) in row_t.iter_mut().zip(row.iter()) {
            *t = T::from(s);
        }
        let (row, row_t) = (&*row, &*row_t);
        let (span, w) = (row.len(), raw.nir_width());
        let at = v * w + x_lo;
        for (acc, plane) in self.epoch_sums.iter_mut().zip(basis.planes) {
            let q = &plane.q[at..][..span];
            acc.iter_mut().zip(row_t).zip(q).for_each(|((a, &i), &q)| *a += i * T::from(q));
        }
        if basis.moments {
            let q = &basis.planes[0].q[at..][..span];
            let acc = &mut self.epoch_sums[basis.planes.len()];
            acc.iter_mut().zip(row_t).zip(q).for_each(|((a, &i), &q)| *a += i * T::from(q) * y_hat);
        }
        let ints = &mut self.ints;
        ints.sum_i.iter_mut().zip(row).for_each(|(a, &i)| *a = a.wrapping_add(u32::from(i)));
        ints.sum_ii.iter_mut().zip(row).for_each(|(a, &i)| *a = a.add(Q::square(i)));
        if row.iter().fold(0, |m, &i| m.max(i)) >= max {
            ints.saturated.iter_mut().zip(row).for_each(|(a, &i)| *a = a.wrapping_add(u32::from(i >= max)));
            ints.saturated_rows += 1;
        }
        self.rows_in_epoch += 1;
        if self.rows_in_epoch == self.epoch_rows {
            std::mem::swap(&mut self.epoch_sums, &mut self.last_epoch);
            self.epoch_sums.iter_mut().for_each(|p| p.fill(T::default()));
            self.epoch += 1;
            self.rows_in_epoch = 0;
        }
    }

    avx2_twin! {
        /// The prefix sums now, into `snap`.
        fn snapshot_into, snapshot_into_avx2 => snapshot_into_any(&self, snap: &mut Snapshot<T, Q>)
    }

    #[inline(always)]
    fn snapshot_into_any(&self, snap: &mut Snapshot<T, Q>) {
        snap.epoch = self.epoch;
        for (out, p) in snap.products.iter_mut().zip(&self.epoch_sums) {
            out.copy_from_slice(p);
        }
        let (to, from) = (&mut snap.ints, &self.ints);
        to.sum_i.copy_from_slice(&from.sum_i);
        to.sum_ii.copy_from_slice(&from.sum_ii);
        // with no saturated row yet the counts are all zero, in every snapshot taken so far too
        if from.saturated_rows > 0 {
            to.saturated.copy_from_slice(&from.saturated);
        }
        to.saturated_rows = from.saturated_rows;
    }
}

/// Window column sums of one output row, planar: the product channels in the accumulator type
/// (planes, then the x and y moments), the integer channels exact.
struct Columns<T> {
    products: Vec<Vec<T>>,
    ints: IntSums<u64>,
}

/// Window sums of every cell of `grid` over the NIR channel of `raw`, one output row at a time:
/// `emit(j, sums)` gets row `j` planar, `sums[c * cols + i]` for column `i`, channel `c` (order of
/// [`KernelBasis`]). Same result as [`window_sums_reference`] to rounding (exact for the integer
/// channels).
///
/// Vertically it keeps prefix sums over rows, so each row is read and multiplied once, and
/// snapshots them at the rows where windows start; a window's column sums are the prefix sums at
/// its end minus the snapshot at its start (the products within epochs, see [`Prefix`]; the
/// integer channels exact). Horizontally each window is a
/// short tree of block sums of the column sums in the accumulator type (see [`RowBlocks`]): no
/// running sum, so no drift along the row.
pub fn window_sums<T: Accum>(
    raw: &RawMosaic,
    basis: &KernelBasis,
    grid: &Grid,
    emit: impl FnMut(usize, &[f64]),
) {
    window_sums_rows::<T>(raw, basis, grid, 0..grid.rows(), 0..grid.cols(), emit);
}

/// [`window_sums`] for the cells of output rows `rows` and columns `cols` only: a row strip
/// (strips run on separate threads, each reading the image rows its windows cover), and only the
/// columns whose windows can matter (the projected field leaves the image's sides dark). Only
/// the image columns those windows cover are read; the sums of the other columns stay as they
/// were in the row `emit` gets. The sums of a cell do not depend on the column range: they are
/// those of the whole rows, bit for bit. (They do depend, in the last bits of the f32 products,
/// on where the row strip starts: its epochs start there.)
pub fn window_sums_rows<T: Accum>(
    raw: &RawMosaic,
    basis: &KernelBasis,
    grid: &Grid,
    rows: std::ops::Range<usize>,
    cols: std::ops::Range<usize>,
    emit: impl FnMut(usize, &[f64]),
) {
    window_sums_rows_clipped::<T>(raw, basis, grid, rows, cols, raw.max_value(), emit);
}

/// [`window_sums_rows`] counting the samples at or above `clip_dn` as saturated (instead of
/// those at the ADC maximum only): a sensor whose pixels clip at their full well clips below
/// the ADC's range (issue 13, finding 6).
#[allow(clippy::too_many_arguments)]
pub fn window_sums_rows_clipped<T: Accum>(
    raw: &RawMosaic,
    basis: &KernelBasis,
    grid: &Grid,
    rows: std::ops::Range<usize>,
    cols: std::ops::Range<usize>,
    clip_dn: u16,
    emit: impl FnMut(usize, &[f64]),
) {
    let (w, h, n) = (grid.width, grid.height, grid.window);
    let rows = rows.start..rows.end.min(grid.rows());
    let cols = cols.start..cols.end.min(grid.cols());
    if rows.is_empty() || cols.is_empty() {
        return;
    }
    assert_eq!((raw.nir_width(), raw.nir_height()), (w, h), "grid size");
    for p in basis.planes {
        assert_eq!(p.q.len(), w * h, "basis plane size");
    }
    assert!(basis.channels() <= MAX_CHANNELS, "too many channels");
    let max = u64::from(raw.max_value());
    if (n as u64).saturating_mul(max * max) <= <u32 as Square>::MAX {
        window_sums_with::<T, u32>(raw, basis, grid, rows, cols, clip_dn, emit);
    } else {
        window_sums_with::<T, u64>(raw, basis, grid, rows, cols, clip_dn, emit);
    }
}

/// [`window_sums_rows`] with the sums of squares in `Q` (checked to hold a window's column).
fn window_sums_with<T: Accum, Q: Square>(
    raw: &RawMosaic,
    basis: &KernelBasis,
    grid: &Grid,
    rows: std::ops::Range<usize>,
    cols: std::ops::Range<usize>,
    clip_dn: u16,
    mut emit: impl FnMut(usize, &[f64]),
) {
    let (w, h, n) = (grid.width, grid.height, grid.window);
    let m = basis.channels();
    let n_products = basis.planes.len() + usize::from(basis.moments);
    let max = clip_dn.min(raw.max_value());
    // the image columns the windows of `cols` cover (window starts never decrease along a row)
    let x_lo = grid.x0(cols.start);
    let span = grid.x0(cols.end - 1) + n - x_lo;
    let x_hat: Vec<T> = (x_lo..x_lo + span).map(|x| T::from_f64(centred(x, w))).collect();
    let new_snapshot = || Snapshot {
        epoch: 0,
        products: vec![vec![T::default(); span]; n_products],
        ints: IntSums::zeros(span),
    };
    let mut prefix: Prefix<T, Q> = Prefix::new(span, n_products, n);
    // Snapshots at window-start rows still needed, oldest first (row 0's is all zeros), spares.
    let mut snaps: std::collections::VecDeque<(usize, Snapshot<T, Q>)> = std::collections::VecDeque::new();
    let mut spare: Vec<Snapshot<T, Q>> = Vec::new();
    let zero = new_snapshot();
    let mut columns = Columns::new(span, basis.unknowns());
    let blocks = RowBlocks::new(grid, cols);
    let mut scratch = RunScratch::default();
    let mut scales = [1.0f64; MAX_CHANNELS];
    for (k, p) in basis.planes.iter().enumerate() {
        scales[k] = p.scale;
    }
    if basis.moments {
        scales[basis.planes.len()] = basis.planes[0].scale;
        scales[basis.planes.len() + 1] = basis.planes[0].scale;
    }
    let (mut row, mut row_t) = (vec![0u16; span], vec![T::default(); span]);
    let mut out = vec![0.0f64; grid.cols() * m];
    // The prefix starts at the first row of the strip's first window (`zero` is its snapshot).
    let first_row = grid.y0(rows.start);
    let last_row = grid.y0(rows.end - 1) + n;
    let rows_end = rows.end;
    let (mut next_emit, mut next_start) = (rows.start, rows.start);
    for y in first_row..=last_row.min(h) {
        // Windows ending here: the prefix holds rows first_row..y.
        while next_emit < rows_end && grid.y0(next_emit) + n == y {
            let a = grid.y0(next_emit);
            let start = snaps.iter().find(|(r, _)| *r == a).map_or(&zero, |(_, s)| s);
            prefix.columns_since(start, basis, &x_hat, &mut columns);
            columns.windows_into(&blocks, &mut scratch, &scales, &mut out);
            emit(next_emit, &out);
            next_emit += 1;
            if next_emit < rows_end {
                let keep_from = grid.y0(next_emit);
                while snaps.front().is_some_and(|(r, _)| *r < keep_from) {
                    if let Some((_, s)) = snaps.pop_front() {
                        spare.push(s);
                    }
                }
            }
        }
        if y == last_row.min(h) {
            break;
        }
        while next_start < rows_end && grid.y0(next_start) < y {
            next_start += 1;
        }
        if y > first_row && next_start < rows_end && grid.y0(next_start) == y {
            let mut s = spare.pop().unwrap_or_else(new_snapshot);
            prefix.snapshot_into(&mut s);
            snaps.push_back((y, s));
        }
        prefix.add_row(raw, basis, y, x_lo, &mut row, &mut row_t, T::from_f64(centred(y, h)), max);
    }
}

impl<T: Accum, Q: Square> Prefix<T, Q> {
    avx2_twin! {
        /// Column sums of the rows from the snapshot `start` to now, into `out`.
        fn columns_since, columns_since_avx2 => columns_since_any(&self, start: &Snapshot<T, Q>,
            basis: &KernelBasis, x_hat: &[T], out: &mut Columns<T>)
    }

    #[inline(always)]
    fn columns_since_any(
        &self,
        start: &Snapshot<T, Q>,
        basis: &KernelBasis,
        x_hat: &[T],
        out: &mut Columns<T>,
    ) {
        let np = basis.planes.len();
        // a window spans at most two epochs (`epoch_rows` ≥ the window)
        assert!(start.epoch + 1 >= self.epoch, "window spans more than two epochs");
        let crossed = start.epoch < self.epoch;
        for k in 0..self.epoch_sums.len() {
            // product channel k lands at k for the planes; the y moment (last product) at np + 1
            let slot = if k < np { k } else { np + 1 };
            let (now, then) = (&self.epoch_sums[k], &start.products[k]);
            let o = &mut out.products[slot];
            if crossed {
                let ended = &self.last_epoch[k];
                o.iter_mut()
                    .zip(now.iter().zip(then).zip(ended))
                    .for_each(|(o, ((&n, &t), &e))| *o = (e - t) + n);
            } else {
                o.iter_mut().zip(now.iter().zip(then)).for_each(|(o, (&n, &t))| *o = n - t);
            }
        }
        if basis.moments {
            let (head, tail) = out.products.split_at_mut(np);
            for ((o, &c0), &xh) in tail[0].iter_mut().zip(head[0].iter()).zip(x_hat) {
                *o = c0 * xh;
            }
        }
        let (e, s, o) = (&self.ints, &start.ints, &mut out.ints);
        o.sum_i.iter_mut().zip(e.sum_i.iter().zip(&s.sum_i)).for_each(|(o, (e, s))| *o = e.wrapping_sub(*s));
        o.sum_ii
            .iter_mut()
            .zip(e.sum_ii.iter().zip(&s.sum_ii))
            .for_each(|(o, (e, s))| *o = e.wrapping_sub(*s).to_u64());
        o.saturated_rows = e.saturated_rows - s.saturated_rows;
        if o.saturated_rows > 0 {
            o.saturated
                .iter_mut()
                .zip(e.saturated.iter().zip(&s.saturated))
                .for_each(|(o, (e, s))| *o = e.wrapping_sub(*s));
        }
    }
}

impl<T: Accum> Columns<T> {
    fn new(w: usize, n_products: usize) -> Self {
        Self { products: vec![vec![T::default(); w]; n_products], ints: IntSums::zeros(w) }
    }

    avx2_twin! {
        /// The window sums of one output row from these column sums, into `out` (planar
        /// `channels × cols`, product channels scaled to basis units).
        fn windows_into, windows_into_avx2 => windows_into_any(&self, blocks: &RowBlocks,
            scratch: &mut RunScratch<T>, scales: &[f64; MAX_CHANNELS], out: &mut [f64])
    }

    #[inline(always)]
    fn windows_into_any(
        &self,
        blocks: &RowBlocks,
        scratch: &mut RunScratch<T>,
        scales: &[f64; MAX_CHANNELS],
        out: &mut [f64],
    ) {
        let nc = blocks.cols;
        let mut rows = out.chunks_exact_mut(nc);
        for (c, col) in self.products.iter().enumerate() {
            if let Some(row) = rows.next() {
                blocks.windows(col, &mut scratch.products, scales[c], row);
            }
        }
        let ints = &self.ints;
        if let Some(row) = rows.next() {
            blocks.windows(&ints.sum_i, &mut scratch.narrow, 1.0, row);
        }
        if let Some(row) = rows.next() {
            blocks.windows(&ints.sum_ii, &mut scratch.wide, 1.0, row);
        }
        if let Some(row) = rows.next() {
            if ints.saturated_rows > 0 {
                blocks.windows(&ints.saturated, &mut scratch.narrow, 1.0, row);
            } else {
                row.fill(0.0);
            }
        }
    }
}

/// A value the horizontal pass adds: floats as floats, the integer channels wrapping (exact: a
/// window's true sum fits the type, whatever the wrap of the column sums it is made of).
pub trait Lane: Copy + Default {
    /// `self + o` (wrapping for integers)
    fn add(self, o: Self) -> Self;
    /// as f64
    fn widen(self) -> f64;
}
macro_rules! lane_impl {
    ($add:ident: $($t:ty),*) => {$(
        impl Lane for $t {
            #[inline(always)]
            fn add(self, o: Self) -> Self {
                lane_impl!(@$add self, o)
            }
            #[inline(always)]
            fn widen(self) -> f64 {
                self as f64
            }
        }
    )*};
    (@plain $a:expr, $b:expr) => { $a + $b };
    (@wrapping $a:expr, $b:expr) => { $a.wrapping_add($b) };
}
lane_impl!(plain: f32, f64);
lane_impl!(wrapping: u32, u64);

/// Scratch of the horizontal pass for one value type: block sums and their run sums.
#[derive(Default)]
struct Runs<V> {
    ping: Vec<V>,
    pong: Vec<V>,
    heads: Vec<V>,
    sums: Vec<V>,
}

/// Scratch of the horizontal pass, per value type of the channels.
#[derive(Default)]
struct RunScratch<T> {
    products: Runs<T>,
    narrow: Runs<u32>,
    wide: Runs<u64>,
}

/// Where the windows of an output row lie along x. The windows not clamped at an image edge
/// (the interior) start `stride` columns apart, so cut the row into blocks of `stride` columns
/// starting at the first interior window: interior window `t` is the `whole` blocks from block
/// `t` plus the first `rest` columns of the block after them (`window = whole·stride + rest`).
/// Each window is then a sum of a few block sums, taken for all windows at once in vectorized
/// passes over the ~width/stride blocks, with no running sum to drift. Only the output columns
/// `cols` are summed, from the column sums of the image columns from `x_lo` on.
#[derive(Debug, Clone)]
struct RowBlocks {
    grid: Grid,
    /// output columns (all of the row: `out` holds them all)
    cols: usize,
    /// the output columns summed
    range: std::ops::Range<usize>,
    /// the columns of `range` whose window is not clamped
    interior: (usize, usize),
    /// first image column of the first interior window
    x_first: usize,
    /// the image column of the first column sum
    x_lo: usize,
    whole: usize,
    rest: usize,
}

impl RowBlocks {
    fn new(grid: &Grid, range: std::ops::Range<usize>) -> Self {
        let (s, n, w, cols) = (grid.stride, grid.window, grid.width, grid.cols());
        let unclamped = |i: usize| (i * s + s / 2).checked_sub(n / 2).is_some_and(|x| x + n <= w);
        let first = range.clone().find(|&i| unclamped(i)).unwrap_or(range.end);
        let end = (first..range.end).find(|&i| !unclamped(i)).unwrap_or(range.end);
        let x_first = if first < end { grid.x0(first) } else { 0 };
        let x_lo = grid.x0(range.start);
        Self { grid: *grid, cols, range, interior: (first, end), x_first, x_lo, whole: n / s, rest: n % s }
    }

    /// The window sums of one channel's column sums `col` (one output row, image columns from
    /// `x_lo`), times `scale`, into the columns `range` of `out`.
    #[inline(always)]
    fn windows<V: Lane>(&self, col: &[V], runs: &mut Runs<V>, scale: f64, out: &mut [f64]) {
        let (first, end) = self.interior;
        let x_lo = self.x_lo;
        let interior = end - first;
        let (s, n) = (self.grid.stride, self.grid.window);
        // four interleaved partial sums: a single chain of n dependent additions is slow
        let direct = |x0: usize| {
            let span = &col[x0 - x_lo..][..n];
            let mut acc = [V::default(); 4];
            for quad in span.chunks_exact(4) {
                for (a, &v) in acc.iter_mut().zip(quad) {
                    *a = a.add(v);
                }
            }
            let tail = span.chunks_exact(4).remainder().iter().fold(V::default(), |a, &v| a.add(v));
            acc[0].add(acc[1]).add(acc[2].add(acc[3])).add(tail).widen() * scale
        };
        // clamped windows: those at one edge are all the same window
        let mut last: Option<(usize, f64)> = None;
        for i in (self.range.start..first).chain(end..self.range.end) {
            let x0 = self.grid.x0(i);
            let v = match last {
                Some((x, v)) if x == x0 => v,
                _ => direct(x0),
            };
            out[i] = v;
            last = Some((x0, v));
        }
        if interior == 0 {
            return;
        }
        let Runs { ping, pong, heads, sums } = runs;
        // blocks 0..interior + whole: every window's whole blocks, and the block whose first
        // `rest` columns end it (the last of them only for those columns: it may end past the
        // row)
        let blocks = interior + self.whole;
        // (every value is written below before it is read: resizing keeps the lengths without
        // clearing the scratch each row)
        for v in [&mut *ping, &mut *heads] {
            v.resize(blocks, V::default());
        }
        let src = &col[self.x_first - x_lo..];
        block_sums(&src[..(blocks - 1) * s], s, self.rest, &mut ping[..blocks - 1], &mut heads[..blocks - 1]);
        heads[blocks - 1] = src[(blocks - 1) * s..][..self.rest].iter().fold(V::default(), |a, &v| a.add(v));
        let out = &mut out[first..end];
        if self.whole > 0 {
            ping.truncate(blocks - 1);
            sums.resize(interior, V::default());
            run_sums(ping, pong, self.whole, sums);
            for ((o, &v), &h) in out.iter_mut().zip(sums.iter()).zip(&heads[self.whole..]) {
                *o = v.add(h).widen() * scale;
            }
        } else {
            for (o, &h) in out.iter_mut().zip(heads.iter()) {
                *o = h.widen() * scale;
            }
        }
    }
}

/// `full[k]` = the sum of block `src[k·s .. (k+1)·s]`, `heads[k]` the sum of its first `rest`
/// columns. The common strides get a constant block length, so the loop unrolls and
/// vectorizes.
#[inline(always)]
fn block_sums<V: Lane>(src: &[V], s: usize, rest: usize, full: &mut [V], heads: &mut [V]) {
    #[inline(always)]
    fn fixed<V: Lane, const S: usize>(src: &[V], rest: usize, full: &mut [V], heads: &mut [V]) {
        for ((f, h), c) in full.iter_mut().zip(heads.iter_mut()).zip(src.chunks_exact(S)) {
            let (mut acc, mut head) = (V::default(), V::default());
            for (u, &v) in c.iter().enumerate() {
                acc = acc.add(v);
                if u + 1 == rest {
                    head = acc;
                }
            }
            (*f, *h) = (acc, head);
        }
    }
    match s {
        1 => fixed::<V, 1>(src, rest, full, heads),
        2 => fixed::<V, 2>(src, rest, full, heads),
        4 => fixed::<V, 4>(src, rest, full, heads),
        8 => fixed::<V, 8>(src, rest, full, heads),
        _ => {
            for ((f, h), c) in full.iter_mut().zip(heads.iter_mut()).zip(src.chunks_exact(s)) {
                *h = c[..rest].iter().fold(V::default(), |a, &v| a.add(v));
                *f = c[rest..].iter().fold(*h, |a, &v| a.add(v));
            }
        }
    }
}

/// `out[t]` = the sum of `a` consecutive blocks from `blocks[t]` (`blocks.len()` ≥ `out.len() +
/// a − 1`), by doubling: about 2·log2(a) vectorized passes. `blocks` and `spare` are consumed
/// as scratch.
#[inline(always)]
fn run_sums<V: Lane>(blocks: &mut Vec<V>, spare: &mut Vec<V>, a: usize, out: &mut [V]) {
    let l = out.len();
    // `blocks[k]` holds the sum of `span` blocks from block k, for k < blocks.len()
    let (mut span, mut offset, mut started, mut bits) = (1usize, 0usize, false, a);
    while bits > 0 {
        if bits & 1 == 1 {
            let src = &blocks[offset..offset + l];
            if started {
                out.iter_mut().zip(src).for_each(|(o, &v)| *o = o.add(v));
            } else {
                out.copy_from_slice(src);
                started = true;
            }
            offset += span;
        }
        bits >>= 1;
        if bits > 0 {
            let len = blocks.len() - span;
            spare.clear();
            spare.extend(blocks[..len].iter().zip(&blocks[span..]).map(|(&x, &y)| x.add(y)));
            std::mem::swap(blocks, spare);
            span *= 2;
        }
    }
}

/// Plain oracle of [`window_sums`]: every window summed directly in f64 from the dequantized
/// basis. Returns `cells × channels` sums.
pub fn window_sums_reference(raw: &RawMosaic, basis: &KernelBasis, grid: &Grid) -> Vec<f64> {
    let (w, h) = (grid.width, grid.height);
    let m = basis.channels();
    let np = basis.planes.len();
    let nir = raw.nir_plane();
    let max = f32::from(raw.max_value());
    let mut out = vec![0.0; grid.cells() * m];
    for j in 0..grid.rows() {
        for i in 0..grid.cols() {
            let s = &mut out[(j * grid.cols() + i) * m..][..m];
            for y in grid.y0(j)..grid.y0(j) + grid.window {
                for x in grid.x0(i)..grid.x0(i) + grid.window {
                    let px = y * w + x;
                    let v = f64::from(nir[px]);
                    for (k, p) in basis.planes.iter().enumerate() {
                        s[k] += v * p.value(px);
                    }
                    let mut c = np;
                    if basis.moments {
                        s[c] += v * basis.planes[0].value(px) * centred(x, w);
                        s[c + 1] += v * basis.planes[0].value(px) * centred(y, h);
                        c += 2;
                    }
                    s[c] += v;
                    s[c + 1] += v * v;
                    s[c + 2] += f64::from(u8::from(nir[px] >= max));
                }
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use coax_msgs::coax_msgs::RawFrame;
    use coax_msgs::image::mono16;
    use coax_msgs::std_msgs::Header;
    use proptest::prelude::*;

    fn xorshift(s: &mut u64) -> u64 {
        *s ^= *s << 13;
        *s ^= *s >> 7;
        *s ^= *s << 17;
        *s
    }

    /// A raw frame whose NIR samples are random in 0..=max, some of them at max.
    fn frame(w: usize, h: usize, bits: u8, seed: u64) -> RawFrame {
        frame_saturated_every(w, h, bits, seed, 1)
    }

    /// [`frame`] with samples at max only in every `every`-th NIR row, the first of them row
    /// `every − 1` (the others below max).
    fn frame_saturated_every(w: usize, h: usize, bits: u8, seed: u64, every: usize) -> RawFrame {
        let mut s = seed | 1;
        let max = (1u32 << bits) - 1;
        let samples: Vec<u16> = (0..4 * w * h)
            .map(|k| {
                let r = xorshift(&mut s);
                if (k / (4 * w) + 1).is_multiple_of(every) {
                    if r.is_multiple_of(17) { max as u16 } else { (r % u64::from(max + 1)) as u16 }
                } else {
                    (r % u64::from(max)) as u16
                }
            })
            .collect();
        RawFrame {
            header: Header::new(0, "f"),
            mosaic: "RGBN".into(),
            bit_depth: bits,
            image: mono16(Header::new(0, "f"), 2 * w as u32, 2 * h as u32, &samples),
            ..Default::default()
        }
    }

    fn planes(w: usize, h: usize, count: usize, seed: u64) -> Vec<QuantPlane> {
        let mut s = seed | 3;
        (0..count)
            .map(|k| {
                let v: Vec<f64> = (0..w * h)
                    .map(|_| {
                        let u = (xorshift(&mut s) % 20001) as f64 / 10000.0 - 1.0;
                        if k == 0 { 1.0 + 0.3 * u } else { u }
                    })
                    .collect();
                QuantPlane::new(&v)
            })
            .collect()
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(48))]
        #[test]
        fn fast_matches_reference(
            w in 1usize..60, h in 1usize..45, win in 1usize..40, stride in 1usize..9,
            nplanes in 1usize..6, moments in any::<bool>(), bits in prop::sample::select(vec![8u8, 12, 16]),
            seed in any::<u64>(), saturated_every in prop::sample::select(vec![1usize, 7, 50]),
        ) {
            let nplanes = if moments { nplanes.min(3) } else { nplanes };
            // rows without saturated samples skip the saturated counts: some frames have few
            let f = frame_saturated_every(w, h, bits, seed, saturated_every);
            let raw = RawMosaic::from_raw_frame(&f).unwrap();
            let grid = Grid::new(w, h, win, stride);
            let pl = planes(w, h, nplanes, seed);
            let basis = KernelBasis { planes: &pl, moments };
            let m = basis.channels();
            let reference = window_sums_reference(&raw, &basis, &grid);
            let n = (grid.window * grid.window) as f64;
            let max_i = f64::from(raw.max_value());
            for precision in 0..2 {
                let mut fast = vec![f64::NAN; grid.cells() * m];
                let cols = grid.cols();
                let mut sink = |j: usize, row: &[f64]| {
                    for i in 0..cols {
                        for c in 0..m {
                            fast[(j * cols + i) * m + c] = row[c * cols + i];
                        }
                    }
                };
                if precision == 0 {
                    // in two strips: the split must not change the sums
                    let split = grid.rows() / 2;
                    window_sums_rows::<f32>(&raw, &basis, &grid, 0..split, 0..cols, &mut sink);
                    window_sums_rows::<f32>(&raw, &basis, &grid, split..grid.rows(), 0..cols, &mut sink);
                } else {
                    window_sums::<f64>(&raw, &basis, &grid, &mut sink)
                }
                if precision == 0 {
                    // a range of columns gets the sums of the whole row, bit for bit, reading
                    // only the image columns its windows cover
                    let cols = grid.cols();
                    let lo = (seed % 7) as usize % cols;
                    let hi = cols - (seed / 7 % 5) as usize % (cols - lo);
                    let mut part = vec![f64::NAN; grid.cells() * m];
                    let mut sink = |j: usize, row: &[f64]| {
                        for i in lo..hi {
                            for c in 0..m {
                                part[(j * cols + i) * m + c] = row[c * cols + i];
                            }
                        }
                    };
                    // (in the same strips: a strip's prefix sums start at its first row)
                    let split = grid.rows() / 2;
                    window_sums_rows::<f32>(&raw, &basis, &grid, 0..split, lo..hi, &mut sink);
                    window_sums_rows::<f32>(&raw, &basis, &grid, split..grid.rows(), lo..hi, &mut sink);
                    for j in 0..grid.rows() {
                        for i in lo..hi {
                            let at = (j * cols + i) * m;
                            let bits = |v: &[f64]| v[at..at + m].iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                            prop_assert_eq!(bits(&part), bits(&fast), "cell ({}, {}) of columns {}..{}", i, j, lo, hi);
                        }
                    }
                }
                for (cell, (a, b)) in reference.chunks_exact(m).zip(fast.chunks_exact(m)).enumerate() {
                    // integer channels are exact
                    prop_assert_eq!(&a[m - 3..], &b[m - 3..], "cell {}", cell);
                    // products: within f32 rounding of the largest possible window sum
                    let bound = n * max_i * 1.3;
                    let tol = if precision == 0 { 2e-5 * bound } else { 1e-11 * bound };
                    for c in 0..m - 3 {
                        prop_assert!((a[c] - b[c]).abs() <= tol, "cell {} channel {}: {} vs {}", cell, c, a[c], b[c]);
                    }
                }
            }
        }
    }

    /// The dispatched row kernels (AVX2 on a CPU that has it) and their baseline copies give
    /// bit-identical sums, so the suite's results hold for both builds whichever one it ran.
    #[test]
    fn dispatched_and_baseline_row_kernels_agree_exactly() {
        for (w, h, nplanes, moments, seed) in
            [(61, 20, 3, true, 5u64), (64, 9, 5, false, 9), (7, 5, 3, false, 2)]
        {
            let f = frame(w, h, 16, seed);
            let raw = RawMosaic::from_raw_frame(&f).unwrap();
            let pl = planes(w, h, nplanes, seed);
            let basis = KernelBasis { planes: &pl, moments };
            let n_products = nplanes + usize::from(moments);
            let x_hat: Vec<f32> = (0..w).map(|x| centred(x, w) as f32).collect();
            // epochs of 4 rows: the snapshot's epoch ends before the columns are taken
            let window = 4;
            let (mut a, mut b) = (
                Prefix::<f32, u32>::new(w, n_products, window),
                Prefix::<f32, u32>::new(w, n_products, window),
            );
            (a.epoch_rows, b.epoch_rows) = (window, window);
            let (mut row, mut row_t) = (vec![0u16; w], vec![0f32; w]);
            let snap =
                || Snapshot { epoch: 0, products: vec![vec![0.0; w]; n_products], ints: IntSums::zeros(w) };
            let (mut sa, mut sb) = (snap(), snap());
            // after row h − 3 (h − 2 rows read); every h here has an epoch end in the last two
            let snap_row = h - 3;
            let (mut ca, mut cb) =
                (Columns::<f32>::new(w, basis.unknowns()), Columns::new(w, basis.unknowns()));
            for y in 0..h {
                let y_hat = centred(y, h) as f32;
                a.add_row_any(&raw, &basis, y, 0, &mut row, &mut row_t, y_hat, raw.max_value());
                b.add_row(&raw, &basis, y, 0, &mut row, &mut row_t, y_hat, raw.max_value());
                if y == snap_row {
                    a.snapshot_into_any(&mut sa);
                    b.snapshot_into(&mut sb);
                }
            }
            assert_eq!(sa.epoch + 1, a.epoch, "the test crosses an epoch");
            let bits32 = |v: &[Vec<f32>]| v.iter().flatten().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits32(&a.epoch_sums), bits32(&b.epoch_sums));
            assert_eq!(bits32(&a.last_epoch), bits32(&b.last_epoch));
            assert_eq!(bits32(&sa.products), bits32(&sb.products));
            a.columns_since_any(&sa, &basis, &x_hat, &mut ca);
            b.columns_since(&sb, &basis, &x_hat, &mut cb);
            assert_eq!(bits32(&ca.products), bits32(&cb.products));
            assert_eq!(ca.ints.sum_ii, cb.ints.sum_ii);
        }
    }

    /// With 12-bit samples the sums of squares run in u32: prefix sums over a tall frame wrap,
    /// and a window's sum must still be exact.
    #[test]
    fn sums_of_squares_survive_the_wrap() {
        let (w, h, win) = (210, 400, 200);
        let samples = vec![4095u16; 4 * w * h];
        let f = RawFrame {
            header: Header::new(0, "f"),
            mosaic: "RGBN".into(),
            bit_depth: 12,
            image: mono16(Header::new(0, "f"), 2 * w as u32, 2 * h as u32, &samples),
            ..Default::default()
        };
        let raw = RawMosaic::from_raw_frame(&f).unwrap();
        // a window column holds 200·4095² < 2³², the whole frame's column 400·4095² > 2³²
        assert!(400 * 4095u64 * 4095 > u64::from(u32::MAX));
        let pl = planes(w, h, 1, 7);
        let basis = KernelBasis { planes: &pl, moments: false };
        let grid = Grid::new(w, h, win, 8);
        assert_eq!(grid.window, win);
        let m = basis.channels();
        let expect = 200.0 * 200.0 * 4095.0 * 4095.0;
        let mut rows = 0;
        window_sums::<f32>(&raw, &basis, &grid, |_, row| {
            let cols = grid.cols();
            for i in 0..cols {
                assert_eq!(row[(m - 2) * cols + i], expect);
            }
            rows += 1;
        });
        assert_eq!(rows, grid.rows());
    }

    /// A frame whose samples exceed its declared bit depth gives the sums of the clamped
    /// frame, with those samples counted as saturated (u32 squares of 16-bit values would wrap).
    #[test]
    fn samples_above_the_bit_depth_are_saturated() {
        let (w, h) = (40, 30);
        let mut lying = frame(w, h, 16, 11);
        lying.bit_depth = 12;
        let mut clamped = lying.clone();
        let samples = coax_msgs::image::mono16_samples(&lying.image).unwrap();
        assert!(samples.iter().any(|&s| s > 4095));
        let fixed: Vec<u16> = samples.iter().map(|&s| s.min(4095)).collect();
        clamped.image = mono16(Header::new(0, "f"), 2 * w as u32, 2 * h as u32, &fixed);
        let pl = planes(w, h, 3, 4);
        let basis = KernelBasis { planes: &pl, moments: true };
        let grid = Grid::new(w, h, 16, 4);
        let sums = |f: &RawFrame| {
            let raw = RawMosaic::from_raw_frame(f).unwrap();
            let mut all = Vec::new();
            window_sums::<f32>(&raw, &basis, &grid, |_, row| all.extend_from_slice(row));
            all
        };
        let (a, b) = (sums(&lying), sums(&clamped));
        assert_eq!(a, b);
        // the saturated count of every window is positive (the frame is full of such samples)
        let m = basis.channels();
        let cols = grid.cols();
        assert!(a.chunks_exact(m * cols).all(|row| row[(m - 1) * cols..].iter().all(|&s| s > 0.0)));
        // and the oracle agrees on the integer channels
        let raw = RawMosaic::from_raw_frame(&lying).unwrap();
        let reference = window_sums_reference(&raw, &basis, &grid);
        for (j, row) in a.chunks_exact(m * cols).enumerate() {
            for i in 0..cols {
                for c in m - 3..m {
                    assert_eq!(
                        row[c * cols + i],
                        reference[(j * cols + i) * m + c],
                        "cell {i},{j} channel {c}"
                    );
                }
            }
        }
    }

    #[test]
    fn quantization_is_symmetric_and_bounded() {
        let v = [-2.0, -1.0, 0.0, 0.5, 2.0, f64::NAN];
        let p = QuantPlane::new(&v);
        assert_eq!(p.q[0], -32767);
        assert_eq!(p.q[4], 32767);
        assert_eq!(p.q[5], 0);
        for (i, &x) in v.iter().enumerate().take(5) {
            assert!((p.value(i) - x).abs() <= p.scale / 2.0 + 1e-15);
        }
        assert_eq!(QuantPlane::new(&[0.0, 0.0]).q, vec![0, 0]);
    }
}
