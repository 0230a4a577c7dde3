//! A line chart as a PNG, for the benches that draw one (`bench lifelong --plot`).
//!
//! Why hand-written: the chart is two polylines, a grid, tick numbers and four words. `plotters`
//! would do it, but its text needs a font file or a system font library at run time, and the
//! `image` crate (already a dependency, for the real-data tests) draws lines well enough. The
//! text uses a built-in 5×7 bitmap font with only the glyphs the charts need.

use std::path::Path;

use image::{Rgb, RgbImage};

/// One polyline of the chart.
#[derive(Debug, Clone)]
pub struct Series<'a> {
    pub label: &'a str,
    pub colour: [u8; 3],
    /// y at x = 1, 2, … (the x axis counts from 1, as laps do).
    pub values: &'a [u64],
}

/// A chart of series sharing one x axis (1 … longest series) and one y axis (0 … max value).
#[derive(Debug, Clone)]
pub struct LineChart<'a> {
    pub x_label: &'a str,
    pub y_label: &'a str,
    pub series: Vec<Series<'a>>,
}

const WIDTH: u32 = 800;
const HEIGHT: u32 = 500;
const LEFT: u32 = 90;
const RIGHT: u32 = 30;
const TOP: u32 = 50;
const BOTTOM: u32 = 60;
/// Text is drawn at twice the font's size: 10 × 14 px glyphs, 12 px apart.
const SCALE: u32 = 2;
const ADVANCE: u32 = (GLYPH_WIDTH + 1) * SCALE;

const BLACK: Rgb<u8> = Rgb([0, 0, 0]);
const GREY: Rgb<u8> = Rgb([220, 220, 220]);

impl LineChart<'_> {
    /// Renders the chart.
    pub fn render(&self) -> RgbImage {
        let mut img = RgbImage::from_pixel(WIDTH, HEIGHT, Rgb([255, 255, 255]));
        let n = self.series.iter().map(|s| s.values.len()).max().unwrap_or(0).max(2);
        let max = self.series.iter().flat_map(|s| s.values.iter()).copied().max().unwrap_or(0);
        let y_step = nice_step(max.max(1), 8);
        let y_top = max.max(1).div_ceil(y_step).saturating_mul(y_step);
        let x_step = nice_step(n as u64, 10);
        let (x0, x1) = (f64::from(LEFT), f64::from(WIDTH - RIGHT));
        let (y0, y1) = (f64::from(HEIGHT - BOTTOM), f64::from(TOP));
        let x_of = |x: f64| x0 + (x1 - x0) * (x - 1.0) / (n - 1) as f64;
        let y_of = |v: f64| y0 + (y1 - y0) * v / y_top as f64;

        let mut tick = Some(0u64);
        while let Some(v) = tick.filter(|&v| v <= y_top) {
            let y = y_of(v as f64);
            line(&mut img, (x0, y), (x1, y), GREY);
            let label = v.to_string();
            let w = text_width(&label);
            text(&mut img, LEFT.saturating_sub(8 + w), (y as u32).saturating_sub(7), &label, BLACK);
            tick = v.checked_add(y_step);
        }
        // Ticks at 1 and at the multiples of the step after it.
        let ticks =
            std::iter::once(1).chain((x_step.max(2)..=n as u64).step_by(x_step.max(1) as usize));
        for t in ticks {
            let px = x_of(t as f64);
            line(&mut img, (px, y0), (px, y1), GREY);
            let label = t.to_string();
            text(
                &mut img,
                (px as u32).saturating_sub(text_width(&label) / 2),
                HEIGHT - BOTTOM + 8,
                &label,
                BLACK,
            );
        }
        line(&mut img, (x0, y0), (x1, y0), BLACK);
        line(&mut img, (x0, y0), (x0, y1), BLACK);
        let x_label_width = text_width(self.x_label);
        text(
            &mut img,
            (LEFT + WIDTH - RIGHT).saturating_sub(x_label_width) / 2,
            HEIGHT - 26,
            self.x_label,
            BLACK,
        );
        text(&mut img, 8, 16, self.y_label, BLACK);

        let mut legend_y = TOP + 10;
        for s in &self.series {
            let colour = Rgb(s.colour);
            for (i, w) in s.values.windows(2).enumerate() {
                let a = (x_of((i + 1) as f64), y_of(w[0] as f64));
                let b = (x_of((i + 2) as f64), y_of(w[1] as f64));
                for d in [-1.0, 0.0, 1.0] {
                    line(&mut img, (a.0, a.1 + d), (b.0, b.1 + d), colour);
                }
            }
            let lx = (WIDTH - RIGHT - 60).saturating_sub(text_width(s.label));
            for d in 0..3 {
                let y = f64::from(legend_y + 6 + d);
                line(&mut img, (f64::from(lx), y), (f64::from(lx + 30), y), colour);
            }
            text(&mut img, lx + 40, legend_y, s.label, BLACK);
            legend_y += 2 * ADVANCE;
        }
        img
    }

    /// Renders the chart and writes it as a PNG.
    pub fn save(&self, path: &Path) -> image::ImageResult<()> {
        self.render().save(path)
    }
}

/// The smallest step of the form {1, 2, 5} × 10ᵏ that divides `0 … max` into at most
/// `max_ticks` intervals.
pub fn nice_step(max: u64, max_ticks: u64) -> u64 {
    let mut magnitude = 1u64;
    loop {
        for m in [1, 2, 5] {
            let step = magnitude.saturating_mul(m);
            if max.div_ceil(step) <= max_ticks.max(1) {
                return step;
            }
        }
        magnitude = magnitude.saturating_mul(10);
    }
}

fn line(img: &mut RgbImage, a: (f64, f64), b: (f64, f64), c: Rgb<u8>) {
    let steps = ((b.0 - a.0).abs().max((b.1 - a.1).abs()).ceil() as usize).max(1);
    for i in 0..=steps {
        let t = i as f64 / steps as f64;
        let (x, y) = (a.0 + (b.0 - a.0) * t, a.1 + (b.1 - a.1) * t);
        if x >= 0.0 && y >= 0.0 && (x as u32) < img.width() && (y as u32) < img.height() {
            img.put_pixel(x as u32, y as u32, c);
        }
    }
}

/// Width in pixels of `s` as [`text`] draws it.
pub fn text_width(s: &str) -> u32 {
    (s.chars().count() as u32 * ADVANCE).saturating_sub(SCALE)
}

/// Draws `s` with its top-left corner at (x, y); characters without a glyph are left blank.
pub fn text(img: &mut RgbImage, x: u32, y: u32, s: &str, c: Rgb<u8>) {
    for (i, ch) in s.chars().enumerate() {
        let Some(rows) = glyph(ch) else { continue };
        let gx = x + i as u32 * ADVANCE;
        for (r, bits) in rows.iter().enumerate() {
            for col in 0..GLYPH_WIDTH {
                if bits & (1 << (GLYPH_WIDTH - 1 - col)) == 0 {
                    continue;
                }
                for dy in 0..SCALE {
                    for dx in 0..SCALE {
                        let (px, py) = (gx + col * SCALE + dx, y + r as u32 * SCALE + dy);
                        if px < img.width() && py < img.height() {
                            img.put_pixel(px, py, c);
                        }
                    }
                }
            }
        }
    }
}

const GLYPH_WIDTH: u32 = 5;

/// 5×7 glyphs, one byte per row, the leftmost pixel in bit 4.
fn glyph(ch: char) -> Option<[u8; 7]> {
    Some(match ch {
        '0' => [0x0E, 0x11, 0x13, 0x15, 0x19, 0x11, 0x0E],
        '1' => [0x04, 0x0C, 0x04, 0x04, 0x04, 0x04, 0x0E],
        '2' => [0x0E, 0x11, 0x01, 0x02, 0x04, 0x08, 0x1F],
        '3' => [0x1F, 0x02, 0x04, 0x02, 0x01, 0x11, 0x0E],
        '4' => [0x02, 0x06, 0x0A, 0x12, 0x1F, 0x02, 0x02],
        '5' => [0x1F, 0x10, 0x1E, 0x01, 0x01, 0x11, 0x0E],
        '6' => [0x06, 0x08, 0x10, 0x1E, 0x11, 0x11, 0x0E],
        '7' => [0x1F, 0x01, 0x02, 0x04, 0x08, 0x08, 0x08],
        '8' => [0x0E, 0x11, 0x11, 0x0E, 0x11, 0x11, 0x0E],
        '9' => [0x0E, 0x11, 0x11, 0x0F, 0x01, 0x02, 0x0C],
        'a' => [0x00, 0x00, 0x0E, 0x01, 0x0F, 0x11, 0x0F],
        'b' => [0x10, 0x10, 0x16, 0x19, 0x11, 0x11, 0x1E],
        'c' => [0x00, 0x00, 0x0E, 0x10, 0x10, 0x11, 0x0E],
        'd' => [0x01, 0x01, 0x0D, 0x13, 0x11, 0x11, 0x0F],
        'e' => [0x00, 0x00, 0x0E, 0x11, 0x1F, 0x10, 0x0E],
        'f' => [0x06, 0x09, 0x08, 0x1C, 0x08, 0x08, 0x08],
        'g' => [0x00, 0x00, 0x0F, 0x11, 0x0F, 0x01, 0x0E],
        'h' => [0x10, 0x10, 0x16, 0x19, 0x11, 0x11, 0x11],
        'i' => [0x04, 0x00, 0x0C, 0x04, 0x04, 0x04, 0x0E],
        'k' => [0x10, 0x10, 0x12, 0x14, 0x18, 0x14, 0x12],
        'l' => [0x0C, 0x04, 0x04, 0x04, 0x04, 0x04, 0x0E],
        'm' => [0x00, 0x00, 0x1A, 0x15, 0x15, 0x11, 0x11],
        'n' => [0x00, 0x00, 0x16, 0x19, 0x11, 0x11, 0x11],
        'o' => [0x00, 0x00, 0x0E, 0x11, 0x11, 0x11, 0x0E],
        'p' => [0x00, 0x00, 0x1E, 0x11, 0x1E, 0x10, 0x10],
        'r' => [0x00, 0x00, 0x16, 0x19, 0x10, 0x10, 0x10],
        's' => [0x00, 0x00, 0x0E, 0x10, 0x0E, 0x01, 0x1E],
        't' => [0x08, 0x08, 0x1C, 0x08, 0x08, 0x09, 0x06],
        'u' => [0x00, 0x00, 0x11, 0x11, 0x11, 0x13, 0x0D],
        'v' => [0x00, 0x00, 0x11, 0x11, 0x11, 0x0A, 0x04],
        'w' => [0x00, 0x00, 0x11, 0x11, 0x15, 0x15, 0x0A],
        'y' => [0x00, 0x00, 0x11, 0x11, 0x0F, 0x01, 0x0E],
        '(' => [0x02, 0x04, 0x08, 0x08, 0x08, 0x04, 0x02],
        ')' => [0x08, 0x04, 0x02, 0x02, 0x02, 0x04, 0x08],
        '+' => [0x00, 0x04, 0x04, 0x1F, 0x04, 0x04, 0x00],
        '-' => [0x00, 0x00, 0x00, 0x1F, 0x00, 0x00, 0x00],
        ',' => [0x00, 0x00, 0x00, 0x00, 0x0C, 0x04, 0x08],
        '.' => [0x00, 0x00, 0x00, 0x00, 0x00, 0x0C, 0x0C],
        '/' => [0x00, 0x01, 0x02, 0x04, 0x08, 0x10, 0x00],
        ' ' => [0; 7],
        _ => return None,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nice_steps_are_1_2_5_decades() {
        assert_eq!(nice_step(20_350, 8), 5_000);
        assert_eq!(nice_step(886, 8), 200);
        assert_eq!(nice_step(50, 10), 5);
        assert_eq!(nice_step(51, 10), 10);
        assert_eq!(nice_step(1, 8), 1);
        assert_eq!(nice_step(u64::MAX, 8), 5 * 10u64.pow(18));
        assert_eq!(nice_step(u64::MAX, 1), u64::MAX, "saturates instead of overflowing");
    }

    #[test]
    fn glyphs_fit_five_columns_and_digits_all_exist() {
        for ch in "0123456789abcdefghiklmnoprstuvwy()+-,./ ".chars() {
            let rows = glyph(ch).unwrap_or_else(|| panic!("{ch:?} has a glyph"));
            assert!(rows.iter().all(|r| r >> GLYPH_WIDTH == 0), "{ch:?}");
        }
        assert!(glyph('Q').is_none());
    }

    fn inked(img: &RgbImage, x: std::ops::Range<u32>, y: std::ops::Range<u32>) -> usize {
        x.flat_map(|px| y.clone().map(move |py| (px, py)))
            .filter(|&(px, py)| img.get_pixel(px, py).0 != [255, 255, 255])
            .count()
    }

    #[test]
    fn text_draws_inside_its_box_and_skips_unknown_characters() {
        let mut img = RgbImage::from_pixel(100, 30, Rgb([255, 255, 255]));
        text(&mut img, 2, 3, "1Q", BLACK);
        let glyph_box = inked(&img, 2..2 + GLYPH_WIDTH * SCALE, 3..3 + 7 * SCALE);
        // '1' has 1 + 2 + 4 · 1 + 3 = 10 set pixels, each drawn as a 2×2 block.
        assert_eq!(glyph_box, 10 * 4);
        assert_eq!(inked(&img, 0..100, 0..30), glyph_box, "'Q' draws nothing");
        assert_eq!(text_width("1Q"), 2 * ADVANCE - SCALE);
    }

    #[test]
    fn chart_draws_series_labels_and_survives_edge_cases() {
        let unbounded = [407u64, 1221, 2035];
        let bounded = [407u64, 844, 886];
        let chart = LineChart {
            x_label: "laps",
            y_label: "keyframes",
            series: vec![
                Series { label: "unbounded", colour: [200, 30, 30], values: &unbounded },
                Series { label: "bounded", colour: [30, 60, 200], values: &bounded },
            ],
        };
        let img = chart.render();
        assert_eq!((img.width(), img.height()), (WIDTH, HEIGHT));
        let red = img.pixels().filter(|p| p.0 == [200, 30, 30]).count();
        let blue = img.pixels().filter(|p| p.0 == [30, 60, 200]).count();
        assert!(red > 500 && blue > 500, "red {red} blue {blue}");
        // The y label sits in the top-left corner, the tick numbers left of the axis.
        assert!(inked(&img, 8..8 + text_width("keyframes"), 16..30) > 50);
        assert!(inked(&img, 0..LEFT - 4, TOP..HEIGHT - BOTTOM) > 100);
        // Empty and single-point series render without panicking.
        let empty = LineChart { x_label: "x", y_label: "y", series: vec![] }.render();
        assert_eq!(empty.width(), WIDTH);
        let one = [5u64];
        let single = LineChart {
            x_label: "x",
            y_label: "y",
            series: vec![Series { label: "s", colour: [1, 2, 3], values: &one }],
        };
        assert_eq!(single.render().height(), HEIGHT);
        // Huge values and labels wider than the margins clip instead of overflowing.
        let huge = [u64::MAX - 1, u64::MAX];
        let long = "unbounded unbounded unbounded unbounded unbounded unbounded unbounded";
        let wide = LineChart {
            x_label: long,
            y_label: long,
            series: vec![Series { label: long, colour: [1, 2, 3], values: &huge }],
        };
        assert_eq!(wide.render().width(), WIDTH);
    }
}
