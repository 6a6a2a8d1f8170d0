//! Minimal PNG plots (scatter + lines, axes, tick labels, legend) for calibration reports and
//! benchmark figures, drawn with the `image` crate and a built-in 5×7 bitmap font so no font
//! files or plotting stack are needed.

use image::{Rgb, RgbImage};
use std::path::Path;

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
    /// legend text
    pub label: String,
    /// colour
    pub color: [u8; 3],
    /// (x, y) points; non-finite points are skipped
    pub points: Vec<(f64, f64)>,
    /// drawing style
    pub style: Style,
}

/// A plot.
#[derive(Debug, Clone)]
pub struct Plot {
    /// title (upper case is rendered; lower case is shown as upper case)
    pub title: String,
    /// x axis label
    pub x_label: String,
    /// y axis label
    pub y_label: String,
    /// series
    pub series: Vec<Series>,
    /// logarithmic x axis
    pub log_x: bool,
    /// logarithmic y axis
    pub log_y: bool,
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

const W: u32 = 900;
const H: u32 = 600;
const L: i64 = 80;
const R: i64 = 20;
const T: i64 = 40;
const B: i64 = 60;

fn glyph(c: char) -> [u8; 7] {
    match c.to_ascii_uppercase() {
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
        '+' => [0, 4, 4, 31, 4, 4, 0],
        '=' => [0, 0, 31, 0, 31, 0, 0],
        '(' => [2, 4, 8, 8, 8, 4, 2],
        ')' => [8, 4, 2, 2, 2, 4, 8],
        '/' => [1, 1, 2, 4, 8, 16, 16],
        ':' => [0, 12, 12, 0, 12, 12, 0],
        '%' => [24, 25, 2, 4, 8, 19, 3],
        '_' => [0, 0, 0, 0, 0, 0, 31],
        'µ' => [0, 17, 17, 17, 19, 29, 16],
        'Σ' | 'σ' => [31, 16, 8, 4, 8, 16, 31],
        _ => [0; 7],
    }
}

fn text(img: &mut RgbImage, x: i64, y: i64, s: &str, color: Rgb<u8>) {
    for (i, c) in s.chars().enumerate() {
        let g = glyph(c);
        for (row, bits) in g.iter().enumerate() {
            for col in 0..5 {
                if bits & (1 << (4 - col)) != 0 {
                    put(img, x + i as i64 * 6 + col, y + row as i64, color);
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

fn line(img: &mut RgbImage, (x0, y0): (i64, i64), (x1, y1): (i64, i64), c: Rgb<u8>) {
    let n = (x1 - x0).abs().max((y1 - y0).abs()).max(1);
    for i in 0..=n {
        put(img, x0 + (x1 - x0) * i / n, y0 + (y1 - y0) * i / n, c);
    }
}

fn fmt_tick(v: f64) -> String {
    let a = v.abs();
    if a == 0.0 {
        "0".into()
    } else if !(1e-3..1e5).contains(&a) {
        format!("{v:.1e}")
    } else if a >= 100.0 {
        format!("{v:.0}")
    } else if a >= 1.0 {
        format!("{v:.2}").trim_end_matches('0').trim_end_matches('.').to_owned()
    } else {
        format!("{v:.3}").trim_end_matches('0').trim_end_matches('.').to_owned()
    }
}

impl Plot {
    /// Render to a PNG file.
    pub fn save(&self, path: &Path) -> Result<(), image::ImageError> {
        let mut img = RgbImage::from_pixel(W, H, Rgb([255, 255, 255]));
        let tx = |v: f64| if self.log_x { v.max(1e-300).log10() } else { v };
        let ty = |v: f64| if self.log_y { v.max(1e-300).log10() } else { v };
        let pts: Vec<(f64, f64)> = self
            .series
            .iter()
            .flat_map(|s| s.points.iter().copied())
            .filter(|p| {
                p.0.is_finite() && p.1.is_finite() && (!self.log_x || p.0 > 0.0) && (!self.log_y || p.1 > 0.0)
            })
            .map(|(x, y)| (tx(x), ty(y)))
            .collect();
        let (mut x0, mut x1, mut y0, mut y1) =
            pts.iter().fold((f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY), |a, p| {
                (a.0.min(p.0), a.1.max(p.0), a.2.min(p.1), a.3.max(p.1))
            });
        if !x0.is_finite() {
            (x0, x1, y0, y1) = (0.0, 1.0, 0.0, 1.0);
        }
        if x1 - x0 < 1e-12 {
            x1 = x0 + 1.0;
        }
        if y1 - y0 < 1e-12 {
            y1 = y0 + 1.0;
        }
        let (py, px) = ((y1 - y0) * 0.05, (x1 - x0) * 0.03);
        let (x0, x1, y0, y1) = (x0 - px, x1 + px, y0 - py, y1 + py);
        let (pw, ph) = (W as i64 - L - R, H as i64 - T - B);
        let map = |x: f64, y: f64| -> (i64, i64) {
            (
                L + ((x - x0) / (x1 - x0) * pw as f64) as i64,
                T + ph - ((y - y0) / (y1 - y0) * ph as f64) as i64,
            )
        };
        let grey = Rgb([200, 200, 200]);
        let black = Rgb([0, 0, 0]);
        for i in 0..=5 {
            let fx = x0 + (x1 - x0) * f64::from(i) / 5.0;
            let fy = y0 + (y1 - y0) * f64::from(i) / 5.0;
            let (gx, _) = map(fx, y0);
            let (_, gy) = map(x0, fy);
            line(&mut img, (gx, T), (gx, T + ph), grey);
            line(&mut img, (L, gy), (L + pw, gy), grey);
            let lx = if self.log_x { 10f64.powf(fx) } else { fx };
            let ly = if self.log_y { 10f64.powf(fy) } else { fy };
            text(&mut img, gx - 12, T + ph + 8, &fmt_tick(lx), black);
            let s = fmt_tick(ly);
            text(&mut img, L - 8 - 6 * s.len() as i64, gy - 3, &s, black);
        }
        line(&mut img, (L, T), (L, T + ph), black);
        line(&mut img, (L, T + ph), (L + pw, T + ph), black);
        text(&mut img, L, 14, &self.title, black);
        text(&mut img, L + pw / 2 - 3 * self.x_label.len() as i64, H as i64 - 22, &self.x_label, black);
        text(&mut img, 4, T - 14, &self.y_label, black);
        for (k, s) in self.series.iter().enumerate() {
            let c = Rgb(s.color);
            let mut prev: Option<(i64, i64)> = None;
            for &(x, y) in &s.points {
                if !(x.is_finite() && y.is_finite()) || (self.log_x && x <= 0.0) || (self.log_y && y <= 0.0) {
                    prev = None;
                    continue;
                }
                let p = map(tx(x), ty(y));
                if matches!(s.style, Style::Points | Style::LinePoints) {
                    for dx in -2..=2 {
                        for dy in -2..=2 {
                            put(&mut img, p.0 + dx, p.1 + dy, c);
                        }
                    }
                }
                if matches!(s.style, Style::Line | Style::LinePoints)
                    && let Some(q) = prev
                {
                    line(&mut img, q, p, c);
                }
                prev = Some(p);
            }
            let ly = T + 8 + 12 * k as i64;
            for dx in 0..14 {
                for dy in -1..=1 {
                    put(&mut img, L + pw - 200 + dx, ly + 3 + dy, c);
                }
            }
            text(&mut img, L + pw - 180, ly, &s.label, black);
        }
        img.save(path)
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
    // ticks at a round step giving at most ten of them
    let step = [0.05, 0.1, 0.2, 0.25, 0.5, 1.0, 2.0, 5.0, 10.0]
        .into_iter()
        .find(|s| span / s <= 10.0)
        .unwrap_or(span);
    let mut v = (lo / step).ceil() * step;
    while v <= hi + 1e-9 {
        let x = x0 + ((v - lo) / span * (x1 - x0) as f64).round() as i64;
        line(&mut out, (x, y0 + 12), (x, y0 + 16), black);
        let label = fmt_tick(v);
        text(&mut out, x - 3 * label.len() as i64, y0 + 19, &label, black);
        v += step;
    }
    text(&mut out, x1 + 10, y0 + 3, "M", black);
    let gx = x1 + 30;
    let [r, g, b] = coax_compress::colormap::NO_DEPTH_RGB;
    for x in gx..gx + 12 {
        for y in y0..y0 + 12 {
            put(&mut out, x, y, Rgb([r, g, b]));
        }
    }
    text(&mut out, gx + 16, y0 + 3, "NO DEPTH", black);
    out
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
