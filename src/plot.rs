//! PNG plots for calibration reports and benchmark figures (scatter and lines on round-number
//! axes, a legend placed where the data is not, reference lines, point labels and a key under
//! the plot), drawn with the `image` crate and a built-in 5×7 bitmap font scaled ×2, so no font
//! files or plotting stack are needed.

use image::{Rgb, RgbImage};
use std::path::Path;

/// Why a plot was not written.
#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    /// A label holds a character the built-in font cannot draw: it would vanish from the
    /// picture, so the plot is refused rather than drawn with a hole in its text.
    #[error("plot text {text:?} holds {ch:?}, which the plot font has no glyph for")]
    NoGlyph {
        /// the label
        text: String,
        /// the character
        ch: char,
    },
    /// Encoding or writing the PNG failed.
    #[error(transparent)]
    Image(#[from] image::ImageError),
}

/// How a series is drawn.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Style {
    /// connected line
    Line,
    /// dots
    Points,
    /// dots joined by a line
    LinePoints,
}

/// One data series.
#[derive(Debug, Clone)]
pub struct Series {
    /// legend text (empty: not in the legend, e.g. a fit drawn in its samples' colour)
    pub label: String,
    /// colour
    pub color: [u8; 3],
    /// (x, y) points; non-finite points are skipped
    pub points: Vec<(f64, f64)>,
    /// drawing style
    pub style: Style,
}

/// A plot.
#[derive(Debug, Clone, Default)]
pub struct Plot {
    /// title (drawn in capitals, as is all plot text)
    pub title: String,
    /// x axis label, with its unit
    pub x_label: String,
    /// y axis label, with its unit (drawn upwards beside the axis)
    pub y_label: String,
    /// series
    pub series: Vec<Series>,
    /// logarithmic x axis
    pub log_x: bool,
    /// logarithmic y axis
    pub log_y: bool,
    /// only whole-number ticks on x (an axis that numbers things)
    pub integer_x: bool,
    /// horizontal reference lines `(y, label)`, dashed across the plot, labelled at the right
    pub reference_y: Vec<(f64, String)>,
    /// text beside single points `(x, y, text)`, e.g. the number of a configuration
    pub point_labels: Vec<(f64, f64, String)>,
    /// lines under the plot: a key to numbered points, what the figure assumes
    pub notes: Vec<String>,
}

/// Distinct colours for series.
pub const PALETTE: [[u8; 3]; 8] = [
    [31, 119, 180],
    [255, 127, 14],
    [44, 160, 44],
    [214, 39, 40],
    [148, 103, 189],
    [140, 86, 75],
    [227, 119, 194],
    [23, 190, 207],
];

const W: u32 = 1200;
/// height without the notes
const H_PLOT: u32 = 720;
const T: i64 = 56;
const R: i64 = 36;
const B: i64 = 84;
/// the font's scale: 5×7 glyphs drawn as 10×14
const S: i64 = 2;
/// advance per character and per line of text at scale `S`
const CHAR_W: i64 = 6 * S;
const LINE_H: i64 = 10 * S;

/// The 5×7 glyph of `c` (rows top down, bit 4 the left column); capitals stand for lower case.
fn glyph(c: char) -> Option<[u8; 7]> {
    Some(match c.to_ascii_uppercase() {
        ' ' => [0; 7],
        '0' => [14, 17, 19, 21, 25, 17, 14],
        '1' => [4, 12, 4, 4, 4, 4, 14],
        '2' => [14, 17, 1, 2, 4, 8, 31],
        '3' => [31, 2, 4, 2, 1, 17, 14],
        '4' => [2, 6, 10, 18, 31, 2, 2],
        '5' => [31, 16, 30, 1, 1, 17, 14],
        '6' => [6, 8, 16, 30, 17, 17, 14],
        '7' => [31, 1, 2, 4, 8, 8, 8],
        '8' => [14, 17, 17, 14, 17, 17, 14],
        '9' => [14, 17, 17, 15, 1, 2, 12],
        'A' => [14, 17, 17, 31, 17, 17, 17],
        'B' => [30, 17, 17, 30, 17, 17, 30],
        'C' => [14, 17, 16, 16, 16, 17, 14],
        'D' => [28, 18, 17, 17, 17, 18, 28],
        'E' => [31, 16, 16, 30, 16, 16, 31],
        'F' => [31, 16, 16, 30, 16, 16, 16],
        'G' => [14, 17, 16, 23, 17, 17, 15],
        'H' => [17, 17, 17, 31, 17, 17, 17],
        'I' => [14, 4, 4, 4, 4, 4, 14],
        'J' => [7, 2, 2, 2, 2, 18, 12],
        'K' => [17, 18, 20, 24, 20, 18, 17],
        'L' => [16, 16, 16, 16, 16, 16, 31],
        'M' => [17, 27, 21, 21, 17, 17, 17],
        'N' => [17, 17, 25, 21, 19, 17, 17],
        'O' => [14, 17, 17, 17, 17, 17, 14],
        'P' => [30, 17, 17, 30, 16, 16, 16],
        'Q' => [14, 17, 17, 17, 21, 18, 13],
        'R' => [30, 17, 17, 30, 20, 18, 17],
        'S' => [15, 16, 16, 14, 1, 1, 30],
        'T' => [31, 4, 4, 4, 4, 4, 4],
        'U' => [17, 17, 17, 17, 17, 17, 14],
        'V' => [17, 17, 17, 17, 17, 10, 4],
        'W' => [17, 17, 17, 21, 21, 21, 10],
        'X' => [17, 17, 10, 4, 10, 17, 17],
        'Y' => [17, 17, 10, 4, 4, 4, 4],
        'Z' => [31, 1, 2, 4, 8, 16, 31],
        '.' => [0, 0, 0, 0, 0, 12, 12],
        ',' => [0, 0, 0, 0, 12, 4, 8],
        '-' => [0, 0, 0, 31, 0, 0, 0],
        '−' => [0, 0, 0, 31, 0, 0, 0],
        '–' | '—' => [0, 0, 0, 31, 0, 0, 0],
        '+' => [0, 4, 4, 31, 4, 4, 0],
        '=' => [0, 0, 31, 0, 31, 0, 0],
        '(' => [2, 4, 8, 8, 8, 4, 2],
        ')' => [8, 4, 2, 2, 2, 4, 8],
        '[' => [14, 8, 8, 8, 8, 8, 14],
        ']' => [14, 2, 2, 2, 2, 2, 14],
        '<' => [2, 4, 8, 16, 8, 4, 2],
        '>' => [8, 4, 2, 1, 2, 4, 8],
        '/' => [1, 1, 2, 4, 8, 16, 16],
        ':' => [0, 12, 12, 0, 12, 12, 0],
        ';' => [0, 12, 12, 0, 12, 4, 8],
        '!' => [4, 4, 4, 4, 4, 0, 4],
        '?' => [14, 17, 1, 2, 4, 0, 4],
        '*' => [0, 4, 21, 14, 21, 4, 0],
        '%' => [24, 25, 2, 4, 8, 19, 3],
        '_' => [0, 0, 0, 0, 0, 0, 31],
        '#' => [10, 10, 31, 10, 31, 10, 10],
        '|' => [4, 4, 4, 4, 4, 4, 4],
        '\'' => [4, 4, 8, 0, 0, 0, 0],
        '×' => [0, 17, 10, 4, 10, 17, 0],
        '·' => [0, 0, 0, 12, 12, 0, 0],
        '²' => [12, 2, 4, 8, 14, 0, 0],
        '≈' => [0, 8, 21, 2, 8, 21, 2],
        '≤' => [2, 4, 8, 4, 2, 0, 31],
        '≥' => [8, 4, 2, 4, 8, 0, 31],
        'µ' => [0, 17, 17, 17, 19, 29, 16],
        'σ' => [0, 0, 15, 18, 18, 18, 12],
        'Σ' => [31, 16, 8, 4, 8, 16, 31],
        _ => return None,
    })
}

/// The first character of `s` the font cannot draw.
fn undrawable(s: &str) -> Option<char> {
    s.chars().find(|&c| glyph(c).is_none())
}

/// Width of `s` in pixels at the plot's text scale.
fn text_width(s: &str) -> i64 {
    CHAR_W * s.chars().count() as i64
}

/// `s` at scale `S` with its top-left corner at (x, y).
fn text(img: &mut RgbImage, x: i64, y: i64, s: &str, color: Rgb<u8>) {
    for (i, c) in s.chars().enumerate() {
        let Some(g) = glyph(c) else { continue };
        for (row, bits) in g.iter().enumerate() {
            for col in 0..5 {
                if bits & (1 << (4 - col)) != 0 {
                    fill(img, x + i as i64 * CHAR_W + col * S, y + row as i64 * S, S, S, color);
                }
            }
        }
    }
}

/// `s` at scale `S` reading upwards, the glyphs' tops to the left, starting at (x, y_bottom).
fn text_up(img: &mut RgbImage, x: i64, y_bottom: i64, s: &str, color: Rgb<u8>) {
    for (i, c) in s.chars().enumerate() {
        let Some(g) = glyph(c) else { continue };
        for (row, bits) in g.iter().enumerate() {
            for col in 0..5 {
                if bits & (1 << (4 - col)) != 0 {
                    fill(img, x + row as i64 * S, y_bottom - (i as i64 * CHAR_W + col * S) - S, S, S, color);
                }
            }
        }
    }
}

fn put(img: &mut RgbImage, x: i64, y: i64, c: Rgb<u8>) {
    if x >= 0 && y >= 0 && (x as u32) < img.width() && (y as u32) < img.height() {
        img.put_pixel(x as u32, y as u32, c);
    }
}

fn fill(img: &mut RgbImage, x: i64, y: i64, w: i64, h: i64, c: Rgb<u8>) {
    for yy in y..y + h {
        for xx in x..x + w {
            put(img, xx, yy, c);
        }
    }
}

fn rect(img: &mut RgbImage, x: i64, y: i64, w: i64, h: i64, c: Rgb<u8>) {
    line(img, (x, y), (x + w, y), c);
    line(img, (x, y + h), (x + w, y + h), c);
    line(img, (x, y), (x, y + h), c);
    line(img, (x + w, y), (x + w, y + h), c);
}

fn line(img: &mut RgbImage, (x0, y0): (i64, i64), (x1, y1): (i64, i64), c: Rgb<u8>) {
    let n = (x1 - x0).abs().max((y1 - y0).abs()).max(1);
    for i in 0..=n {
        put(img, x0 + (x1 - x0) * i / n, y0 + (y1 - y0) * i / n, c);
    }
}

/// A line two pixels wide, so data reads against the one-pixel grid.
fn thick_line(img: &mut RgbImage, a: (i64, i64), b: (i64, i64), c: Rgb<u8>) {
    line(img, a, b, c);
    line(img, (a.0, a.1 + 1), (b.0, b.1 + 1), c);
}

fn marker(img: &mut RgbImage, (x, y): (i64, i64), c: Rgb<u8>) {
    fill(img, x - 3, y - 3, 7, 7, c);
}

fn fmt_tick(v: f64) -> String {
    let a = v.abs();
    if a == 0.0 {
        "0".into()
    } else if !(1e-3..1e6).contains(&a) {
        format!("{v:.1e}")
    } else if a >= 100.0 {
        format!("{v:.0}")
    } else if a >= 1.0 {
        format!("{v:.2}").trim_end_matches('0').trim_end_matches('.').to_owned()
    } else {
        format!("{v:.3}").trim_end_matches('0').trim_end_matches('.').to_owned()
    }
}

/// Round ticks over `[lo, hi]`: a step of 1, 2, 2.5 or 5 × 10^k giving at most `max_ticks`,
/// and the labels, all with the decimals the step needs (0.5, 1.0, 1.5, not 0.5, 1, 1.5).
fn linear_ticks(lo: f64, hi: f64, max_ticks: usize, integer: bool) -> Vec<(f64, String)> {
    let span = (hi - lo).max(f64::MIN_POSITIVE);
    let raw = span / max_ticks.max(1) as f64;
    let mag = 10f64.powf(raw.log10().floor());
    let mut step =
        [1.0, 2.0, 2.5, 5.0, 10.0].into_iter().map(|m| m * mag).find(|s| *s >= raw).unwrap_or(10.0 * mag);
    if integer {
        step = step.max(1.0).round();
    }
    let decimals = {
        let d = (-(step.log10() + 1e-9).floor()).max(0.0) as usize;
        // a step of 2.5 × 10^k needs one digit more than 10^k
        if ((step / 10f64.powf(step.log10().floor())) - 2.5).abs() < 1e-6 { d + 1 } else { d }
    };
    let extreme = step < 1e-4 || lo.abs().max(hi.abs()) >= 1e6;
    let first = (lo / step).ceil();
    let last = (hi / step).floor();
    let mut ticks = Vec::new();
    let mut k = first;
    while k <= last && ticks.len() < 4 * max_ticks {
        let v = k * step;
        let v = if v.abs() < step * 1e-9 { 0.0 } else { v };
        let label = if extreme { fmt_tick(v) } else { format!("{v:.decimals$}") };
        ticks.push((v, label));
        k += 1.0;
    }
    ticks
}

/// Ticks of a logarithmic axis over `[lo, hi]` (values, both > 0): the decades, with their 2 and
/// 5 multiples when fewer than four decades show, and round linear ticks when the range is
/// narrower than that.
fn log_ticks(lo: f64, hi: f64) -> Vec<(f64, String)> {
    let (k0, k1) = (lo.log10().floor() as i32, hi.log10().ceil() as i32);
    let pick = |mults: &[f64]| -> Vec<(f64, String)> {
        (k0..=k1)
            .flat_map(|k| mults.iter().map(move |m| m * 10f64.powi(k)))
            .filter(|v| *v >= lo * (1.0 - 1e-9) && *v <= hi * (1.0 + 1e-9))
            .map(|v| (v, fmt_tick(v)))
            .collect()
    };
    let decades = pick(&[1.0]);
    if decades.len() >= 4 {
        return decades;
    }
    let finer = pick(&[1.0, 2.0, 5.0]);
    if finer.len() >= 3 {
        return finer;
    }
    linear_ticks(lo, hi, 6, false).into_iter().filter(|(v, _)| *v > 0.0).collect()
}

/// `s` broken at spaces into lines of at most `max_chars` (a longer word stands alone), the
/// lines after the first indented.
fn wrap(s: &str, max_chars: usize) -> Vec<String> {
    let mut lines = Vec::new();
    let mut current = String::new();
    for word in s.split(' ') {
        let len = current.chars().count();
        if len > 0 && len + 1 + word.chars().count() > max_chars {
            lines.push(std::mem::replace(&mut current, "   ".to_owned()));
        } else if len > 0 {
            current.push(' ');
        }
        current.push_str(word);
    }
    lines.push(current);
    lines
}

impl Plot {
    /// Every text the plot draws.
    fn texts(&self) -> impl Iterator<Item = &str> {
        [self.title.as_str(), &self.x_label, &self.y_label]
            .into_iter()
            .chain(self.series.iter().map(|s| s.label.as_str()))
            .chain(self.reference_y.iter().map(|r| r.1.as_str()))
            .chain(self.point_labels.iter().map(|p| p.2.as_str()))
            .chain(self.notes.iter().map(String::as_str))
    }

    /// Draw the plot.
    pub fn render(&self) -> Result<RgbImage, PlotError> {
        if let Some((text, ch)) = self.texts().find_map(|t| undrawable(t).map(|c| (t, c))) {
            return Err(PlotError::NoGlyph { text: text.to_owned(), ch });
        }
        let drawable = |x: f64, y: f64| {
            x.is_finite() && y.is_finite() && (!self.log_x || x > 0.0) && (!self.log_y || y > 0.0)
        };
        let tx = |v: f64| if self.log_x { v.log10() } else { v };
        let ty = |v: f64| if self.log_y { v.log10() } else { v };
        let data: Vec<(f64, f64)> = self
            .series
            .iter()
            .flat_map(|s| s.points.iter().copied())
            .chain(self.reference_y.iter().map(|r| (f64::NAN, r.0)))
            .collect();
        let xs = data.iter().filter(|p| drawable(p.0, p.1)).map(|p| tx(p.0));
        let ys = data.iter().filter(|p| p.1.is_finite() && (!self.log_y || p.1 > 0.0)).map(|p| ty(p.1));
        let range = |it: &mut dyn Iterator<Item = f64>| {
            let (lo, hi) = it.fold((f64::INFINITY, f64::NEG_INFINITY), |a, v| (a.0.min(v), a.1.max(v)));
            if !lo.is_finite() {
                (0.0, 1.0)
            } else if hi - lo < 1e-12 {
                (lo - 0.5, hi + 0.5)
            } else {
                (lo, hi)
            }
        };
        let (x0, x1) = range(&mut xs.into_iter());
        let (y0, y1) = range(&mut ys.into_iter());
        let (px, py) = ((x1 - x0) * 0.04, (y1 - y0) * 0.06);
        let (x0, x1, y0, y1) = (x0 - px, x1 + px, y0 - py, y1 + py);
        let ticks = |lo: f64, hi: f64, log: bool, integer: bool| {
            // an axis that numbers things ticks every number while they fit
            let max_ticks = if integer { 24 } else { 8 };
            if log {
                log_ticks(10f64.powf(lo), 10f64.powf(hi))
            } else {
                linear_ticks(lo, hi, max_ticks, integer)
            }
        };
        let x_ticks = ticks(x0, x1, self.log_x, self.integer_x);
        let y_ticks = ticks(y0, y1, self.log_y, false);
        let y_tick_w = y_ticks.iter().map(|t| text_width(&t.1)).max().unwrap_or(0);
        let l = 16 + 14 + 16 + y_tick_w + 10;
        let note_cols: i64 = if self.notes.len() > 8 { 2 } else { 1 };
        let col_w = (W as i64 - 2 * 16) / note_cols;
        let notes: Vec<String> = self
            .notes
            .iter()
            .flat_map(|n| wrap(n, usize::try_from((col_w - 16) / CHAR_W).unwrap_or(1).max(1)))
            .collect();
        let note_rows = (notes.len() as i64 + note_cols - 1) / note_cols;
        let height = H_PLOT as i64 + if note_rows > 0 { note_rows * LINE_H + 16 } else { 0 };
        let mut img = RgbImage::from_pixel(W, height as u32, Rgb([255, 255, 255]));
        let (pw, ph) = (W as i64 - l - R, H_PLOT as i64 - T - B);
        let map = |x: f64, y: f64| -> (i64, i64) {
            (
                l + ((tx(x) - x0) / (x1 - x0) * pw as f64).round() as i64,
                T + ph - ((ty(y) - y0) / (y1 - y0) * ph as f64).round() as i64,
            )
        };
        let grid = Rgb([225, 225, 225]);
        let black = Rgb([0, 0, 0]);
        let dark = Rgb([90, 90, 90]);
        for (v, label) in &x_ticks {
            let (gx, _) = map(*v, if self.log_y { 10f64.powf(y0) } else { y0 });
            line(&mut img, (gx, T), (gx, T + ph), grid);
            line(&mut img, (gx, T + ph), (gx, T + ph + 6), black);
            text(&mut img, gx - text_width(label) / 2, T + ph + 12, label, black);
        }
        for (v, label) in &y_ticks {
            let (_, gy) = map(if self.log_x { 10f64.powf(x0) } else { x0 }, *v);
            line(&mut img, (l, gy), (l + pw, gy), grid);
            line(&mut img, (l - 6, gy), (l, gy), black);
            text(&mut img, l - 10 - text_width(label), gy - 7, label, black);
        }
        rect(&mut img, l, T, pw, ph, black);
        text(&mut img, l, 18, &self.title, black);
        text(&mut img, l + pw / 2 - text_width(&self.x_label) / 2, T + ph + 44, &self.x_label, black);
        text_up(&mut img, 16, T + ph / 2 + text_width(&self.y_label) / 2, &self.y_label, black);
        let mut ref_label_px = Vec::new();
        for (y, label) in &self.reference_y {
            if !(y.is_finite() && (!self.log_y || *y > 0.0)) {
                continue;
            }
            let (_, gy) = map(if self.log_x { 10f64.powf(x0) } else { x0 }, *y);
            for x in (l..l + pw).step_by(12) {
                line(&mut img, (x, gy), ((x + 6).min(l + pw), gy), dark);
            }
            let (lx, ly) = (l + pw - 8 - text_width(label), gy - 18);
            text(&mut img, lx, ly, label, dark);
            // the legend keeps clear of the label as of data
            ref_label_px.extend((0..=4).map(|k| (lx + text_width(label) * k / 4, ly + 7)));
        }
        let mut points_px = ref_label_px;
        for s in &self.series {
            let c = Rgb(s.color);
            let mut prev: Option<(i64, i64)> = None;
            for &(x, y) in &s.points {
                if !drawable(x, y) {
                    prev = None;
                    continue;
                }
                let p = map(x, y);
                points_px.push(p);
                if matches!(s.style, Style::Points | Style::LinePoints) {
                    marker(&mut img, p, c);
                }
                if matches!(s.style, Style::Line | Style::LinePoints)
                    && let Some(q) = prev
                {
                    thick_line(&mut img, q, p, c);
                }
                prev = Some(p);
            }
        }
        // Point labels go beside their point where no earlier label is (points that nearly
        // coincide would otherwise print their numbers over each other).
        let mut taken: Vec<(i64, i64, i64, i64)> = Vec::new();
        let overlaps = |a: &(i64, i64, i64, i64), b: &(i64, i64, i64, i64)| {
            a.0 < b.0 + b.2 && b.0 < a.0 + a.2 && a.1 < b.1 + b.3 && b.1 < a.1 + a.3
        };
        for (x, y, label) in &self.point_labels {
            if !drawable(*x, *y) {
                continue;
            }
            let (px, py) = map(*x, *y);
            let (w, h) = (text_width(label), 14);
            let candidates = [
                (px + 7, py - 18),
                (px + 7, py + 4),
                (px - 7 - w, py - 18),
                (px - 7 - w, py + 4),
                (px + 7, py - 36),
                (px + 7, py + 22),
                (px - 7 - w, py - 36),
                (px - 7 - w, py + 22),
                (px - w / 2, py - 54),
                (px - w / 2, py + 40),
            ];
            let spot = candidates
                .iter()
                .map(|&(cx, cy)| (cx, cy, w, h))
                .find(|r| !taken.iter().any(|t| overlaps(r, t)))
                .unwrap_or((candidates[0].0, candidates[0].1, w, h));
            taken.push(spot);
            text(&mut img, spot.0, spot.1, label, black);
        }
        // The legend: one entry per label and colour, in the corner with the fewest points.
        let mut entries: Vec<&Series> = Vec::new();
        for s in &self.series {
            if !s.label.is_empty() && !entries.iter().any(|e| e.label == s.label && e.color == s.color) {
                entries.push(s);
            }
        }
        if !entries.is_empty() {
            let bw = 48 + entries.iter().map(|e| text_width(&e.label)).max().unwrap_or(0) + 12;
            let bh = entries.len() as i64 * LINE_H + 12;
            let corners = [
                (l + pw - bw - 10, T + 10),
                (l + 10, T + 10),
                (l + pw - bw - 10, T + ph - bh - 10),
                (l + 10, T + ph - bh - 10),
            ];
            let covered = |&(bx, by): &(i64, i64)| {
                points_px
                    .iter()
                    .filter(|p| p.0 >= bx && p.0 <= bx + bw && p.1 >= by && p.1 <= by + bh)
                    .count()
            };
            let (bx, by) = corners.iter().copied().min_by_key(covered).unwrap_or(corners[0]);
            fill(&mut img, bx, by, bw, bh, Rgb([255, 255, 255]));
            rect(&mut img, bx, by, bw, bh, dark);
            for (k, e) in entries.iter().enumerate() {
                let c = Rgb(e.color);
                let y = by + 8 + k as i64 * LINE_H;
                if matches!(e.style, Style::Line | Style::LinePoints) {
                    thick_line(&mut img, (bx + 8, y + 6), (bx + 36, y + 6), c);
                }
                if matches!(e.style, Style::Points | Style::LinePoints) {
                    marker(&mut img, (bx + 22, y + 6), c);
                }
                text(&mut img, bx + 48, y, &e.label, black);
            }
        }
        for (k, note) in notes.iter().enumerate() {
            let (col, row) = (k as i64 / note_rows.max(1), k as i64 % note_rows.max(1));
            text(&mut img, 16 + col * col_w, H_PLOT as i64 + 4 + row * LINE_H, note, black);
        }
        Ok(img)
    }

    /// Render to a PNG file.
    pub fn save(&self, path: &Path) -> Result<(), PlotError> {
        Ok(self.render()?.save(path)?)
    }
}

/// `img` with a depth colour bar below it: the Turbo map over `range_m` with ticks labelled in
/// metres, and the grey of "no depth" beside it, so the picture reads without a legend file.
pub fn with_depth_bar(img: &RgbImage, range_m: (f32, f32)) -> RgbImage {
    let (w, h) = img.dimensions();
    const STRIP: u32 = 40;
    let mut out = RgbImage::from_pixel(w, h + STRIP, Rgb([255, 255, 255]));
    image::imageops::replace(&mut out, img, 0, 0);
    let black = Rgb([0, 0, 0]);
    let y0 = i64::from(h) + 6;
    let (x0, x1) = (10i64, (i64::from(w.min(1024)) - 150).max(60));
    let (lo, hi) = (f64::from(range_m.0), f64::from(range_m.1));
    let span = (hi - lo).max(f64::EPSILON);
    for x in x0..=x1 {
        let t = (x - x0) as f32 / (x1 - x0) as f32;
        let c = Rgb(coax_compress::colormap::turbo(t));
        for y in y0..y0 + 12 {
            put(&mut out, x, y, c);
        }
    }
    // round ticks, as many as their labels leave room for
    let room = usize::try_from((x1 - x0) / 80).unwrap_or(0).clamp(2, 10);
    for (v, label) in linear_ticks(lo, hi, room, false) {
        let x = x0 + ((v - lo) / span * (x1 - x0) as f64).round() as i64;
        line(&mut out, (x, y0 + 12), (x, y0 + 16), black);
        text(&mut out, x - text_width(&label) / 2, y0 + 19, &label, black);
    }
    text(&mut out, x1 + 6, y0, "M", black);
    let gx = x1 + 30;
    let [r, g, b] = coax_compress::colormap::NO_DEPTH_RGB;
    for x in gx..gx + 12 {
        for y in y0..y0 + 12 {
            put(&mut out, x, y, Rgb([r, g, b]));
        }
    }
    text(&mut out, gx + 16, y0, "NO DEPTH", black);
    out
}

/// `img` (a map the size of the sensor) with a title above it and a caption under it: one line
/// per entry, led by a colour swatch when the entry names a colour in the picture.
pub fn with_caption(
    img: &RgbImage,
    title: &str,
    caption: &[(Option<[u8; 3]>, String)],
) -> Result<RgbImage, PlotError> {
    for t in std::iter::once(title).chain(caption.iter().map(|c| c.1.as_str())) {
        if let Some(ch) = undrawable(t) {
            return Err(PlotError::NoGlyph { text: t.to_owned(), ch });
        }
    }
    let (w, h) = img.dimensions();
    let widest =
        std::iter::once(title).chain(caption.iter().map(|c| c.1.as_str())).map(text_width).max().unwrap_or(0);
    let out_w = (i64::from(w) + 32).max(widest + 32 + 28);
    let top = 16 + LINE_H + 8;
    let out_h = top + i64::from(h) + 12 + caption.len() as i64 * LINE_H + 12;
    let mut out = RgbImage::from_pixel(out_w as u32, out_h as u32, Rgb([255, 255, 255]));
    image::imageops::replace(&mut out, img, 16, top);
    let black = Rgb([0, 0, 0]);
    text(&mut out, 16, 16, title, black);
    rect(&mut out, 15, top - 1, i64::from(w) + 1, i64::from(h) + 1, black);
    for (k, (swatch, line_text)) in caption.iter().enumerate() {
        let y = top + i64::from(h) + 12 + k as i64 * LINE_H;
        let mut x = 16;
        if let Some(c) = swatch {
            fill(&mut out, x, y, 14, 14, Rgb(*c));
            rect(&mut out, x, y, 14, 14, black);
            x += 28;
        }
        text(&mut out, x, y, line_text, black);
    }
    Ok(out)
}

#[cfg(test)]
mod depth_bar_tests {
    use super::*;

    #[test]
    fn the_bar_runs_from_near_to_far_below_the_picture() {
        let img = RgbImage::from_pixel(400, 10, Rgb([1, 2, 3]));
        let out = with_depth_bar(&img, (0.3, 2.2));
        assert_eq!(out.dimensions(), (400, 50));
        assert_eq!(*out.get_pixel(5, 5), Rgb([1, 2, 3]));
        let near = out.get_pixel(10, 20).0;
        let far = out.get_pixel(250, 20).0;
        assert_eq!(near, coax_compress::colormap::TURBO[0]);
        assert_eq!(far, coax_compress::colormap::TURBO[255]);
        // tick labels are drawn (black pixels under the bar)
        let labels = (0..400)
            .flat_map(|x| (35..45).map(move |y| (x, y)))
            .filter(|&(x, y)| out.get_pixel(x, y).0 == [0, 0, 0]);
        assert!(labels.count() > 50);
    }
}

#[cfg(test)]
mod plot_tests {
    use super::*;

    fn labels(t: &[(f64, String)]) -> Vec<&str> {
        t.iter().map(|t| t.1.as_str()).collect()
    }

    #[test]
    fn linear_ticks_fall_on_round_numbers_with_one_number_of_decimals() {
        assert_eq!(labels(&linear_ticks(0.013, 0.87, 8, false)), ["0.2", "0.4", "0.6", "0.8"]);
        assert_eq!(
            labels(&linear_ticks(0.013, 0.87, 9, false)),
            ["0.1", "0.2", "0.3", "0.4", "0.5", "0.6", "0.7", "0.8"]
        );
        assert_eq!(
            labels(&linear_ticks(0.3, 2.2, 8, false)),
            ["0.50", "0.75", "1.00", "1.25", "1.50", "1.75", "2.00"]
        );
        assert_eq!(labels(&linear_ticks(-3.2, 41.0, 8, false)), ["0", "10", "20", "30", "40"]);
        // an axis that numbers things has no tick between two of them
        assert_eq!(labels(&linear_ticks(-0.4, 3.4, 8, true)), ["0", "1", "2", "3"]);
    }

    #[test]
    fn log_ticks_are_decades_or_their_round_multiples() {
        assert_eq!(labels(&log_ticks(0.7, 3000.0)), ["1", "10", "100", "1000"]);
        assert_eq!(labels(&log_ticks(1.5, 40.0)), ["2", "5", "10", "20"]);
        let narrow = log_ticks(2.1, 3.9);
        assert!(narrow.len() >= 3 && narrow.iter().all(|t| t.0 >= 2.1 && t.0 <= 3.9), "{narrow:?}");
    }

    #[test]
    fn long_notes_wrap_at_spaces() {
        assert_eq!(wrap("a bb ccc dddd", 6), ["a bb", "   ccc", "   dddd"]);
        assert_eq!(wrap("short", 40), ["short"]);
    }

    #[test]
    fn a_label_the_font_cannot_draw_is_refused_naming_it() {
        let plot = Plot { title: "VARIANCE (DN²) ∮".into(), ..Plot::default() };
        let err = plot.render().expect_err("∮ has no glyph");
        assert!(err.to_string().contains('∮'), "{err}");
        let plot = Plot { title: "VARIANCE (DN²) ≤ σ·2".into(), ..Plot::default() };
        assert!(plot.render().is_ok());
    }

    fn ink(img: &RgbImage, x0: u32, x1: u32, y0: u32, y1: u32, c: [u8; 3]) -> usize {
        (x0..x1)
            .flat_map(|x| (y0..y1).map(move |y| (x, y)))
            .filter(|&(x, y)| img.get_pixel(x, y).0 == c)
            .count()
    }

    #[test]
    fn the_legend_goes_where_the_data_is_not_and_the_key_below_the_plot() {
        // data only in the upper right: the legend box must avoid that corner
        let plot = Plot {
            title: "T".into(),
            x_label: "X (M)".into(),
            y_label: "Y (MM)".into(),
            series: vec![Series {
                label: "samples".into(),
                color: PALETTE[3],
                points: (0..50)
                    .map(|i| (10.0 + f64::from(i) * 0.01, 10.0 + f64::from(i) * 0.01))
                    .chain([(0.0, 0.0)])
                    .collect(),
                style: Style::Points,
            }],
            notes: vec!["1 FIRST".into(), "2 SECOND".into()],
            ..Plot::default()
        };
        let img = plot.render().expect("drawable");
        assert_eq!(img.height(), H_PLOT + 2 * LINE_H as u32 + 16);
        let (w, h) = (img.width(), H_PLOT);
        let red = PALETTE[3];
        // 50 overlapping 7 × 7 markers along a diagonal
        let upper_right = ink(&img, w / 2, w, 0, h / 2, red);
        assert!(upper_right > 300, "data drawn: {upper_right}");
        let legend_dark =
            ink(&img, w / 2, w, h / 2, h, [90, 90, 90]) + ink(&img, 0, w / 2, 0, h / 2, [90, 90, 90]);
        assert!(legend_dark > 100, "the legend's frame is in a corner without data");
        // the key's text is under the plot
        assert!(ink(&img, 0, w, h, img.height(), [0, 0, 0]) > 100);
    }
}
