//! Plots as PNG-ready RGB images: axes with numbered ticks, a title, axis names and a
//! legend, for the training loss, the precision/recall curves and the studies. The
//! curves go through [`draw::line`](crate::draw::line); the text is embedded-graphics'
//! monospaced bitmap fonts, so a plot needs no font installed on the machine.

use crate::draw::{Pen, line};
use embedded_graphics::Drawable;
use embedded_graphics::mono_font::ascii::{FONT_6X10, FONT_7X13_BOLD};
use embedded_graphics::mono_font::{MonoFont, MonoTextStyle};
use embedded_graphics::pixelcolor::Rgb888;
use embedded_graphics::prelude::{DrawTarget, OriginDimensions, Pixel, Point, RgbColor, Size};
use embedded_graphics::text::{Alignment, Baseline, Text, TextStyleBuilder};
use image::{Rgb, RgbImage};

/// One curve of a [`Plot`]: its points `(x, y)` in data units, joined in order (a
/// non-finite point breaks the curve), or drawn as dots.
#[derive(Debug, Clone, PartialEq)]
pub struct Series {
    /// Its name in the legend (empty: not in the legend).
    pub name: String,
    /// Points in data units.
    pub points: Vec<(f64, f64)>,
    /// Its pen.
    pub pen: Pen,
    /// Dots (5x5 squares) at the points instead of a polyline.
    pub dots: bool,
}

impl Series {
    /// A polyline through `points`.
    pub fn line(name: &str, points: Vec<(f64, f64)>, pen: Pen) -> Series {
        Series { name: name.into(), points, pen, dots: false }
    }

    /// Dots at `points`.
    pub fn dots(name: &str, points: Vec<(f64, f64)>, pen: Pen) -> Series {
        Series { name: name.into(), points, pen, dots: true }
    }
}

/// Where the legend sits inside the plotting area: the corner the curves leave free.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Corner {
    /// Top right (falling curves: losses, precision/recall).
    #[default]
    TopRight,
    /// Top left (rising curves).
    TopLeft,
    /// Bottom right.
    BottomRight,
}

/// An x–y plot: the ranges, the text around it, horizontal reference lines, the series.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Plot {
    /// Above the plot.
    pub title: String,
    /// Under the x axis.
    pub x_name: String,
    /// Above the y axis.
    pub y_name: String,
    /// The x range in data units.
    pub x: (f64, f64),
    /// The y range in data units.
    pub y: (f64, f64),
    /// Named x positions instead of numbered ticks (a categorical axis), when not empty.
    pub x_ticks: Vec<(f64, String)>,
    /// Horizontal reference lines (dashed), each named at its right end.
    pub marks: Vec<(f64, String)>,
    /// The curves, drawn in order.
    pub series: Vec<Series>,
    /// The legend's corner.
    pub legend: Corner,
}

/// Margins around the plotting area, in pixels: room for the tick labels (left and
/// bottom), the axis names and the title.
const LEFT: f32 = 64.0;
const RIGHT: f32 = 24.0;
const TOP: f32 = 40.0;
const BOTTOM: f32 = 40.0;
const INK: [u8; 3] = [40, 40, 40];
const GRID: [u8; 3] = [225, 225, 225];
const MARK: [u8; 3] = [90, 90, 90];

impl Plot {
    /// A plot of `x` against `y` ranges with its title and axis names.
    pub fn new(title: &str, x_name: &str, y_name: &str, x: (f64, f64), y: (f64, f64)) -> Plot {
        Plot { title: title.into(), x_name: x_name.into(), y_name: y_name.into(), x, y, ..Plot::default() }
    }

    /// Draw it on a white image of `size` pixels.
    pub fn render(&self, size: (u32, u32)) -> RgbImage {
        let (w, h) = (size.0 as f32, size.1 as f32);
        let mut img = RgbImage::from_pixel(size.0, size.1, Rgb([255, 255, 255]));
        let span = |(lo, hi): (f64, f64)| if hi > lo { (lo, hi) } else { (lo - 0.5, lo + 0.5) };
        let (x, y) = (span(self.x), span(self.y));
        let (x0, x1, y0, y1) = (LEFT, (w - RIGHT).max(LEFT + 1.0), (h - BOTTOM).max(TOP + 1.0), TOP);
        let px = |v: f64| x0 + ((v - x.0) / (x.1 - x.0)) as f32 * (x1 - x0);
        let py = |v: f64| y0 - ((v - y.0) / (y.1 - y.0)) as f32 * (y0 - y1);
        let small = &FONT_6X10;
        let y_ticks = ticks(y.0, y.1);
        for (v, label) in &y_ticks {
            line(&mut img, (x0, py(*v)), (x1, py(*v)), Pen::solid(GRID));
            text(&mut img, label, (x0 - 6.0, py(*v)), small, Alignment::Right);
        }
        let x_ticks = if self.x_ticks.is_empty() { ticks(x.0, x.1) } else { self.x_ticks.clone() };
        for (v, label) in &x_ticks {
            line(&mut img, (px(*v), y0), (px(*v), y1), Pen::solid(GRID));
            text(&mut img, label, (px(*v), y0 + 10.0), small, Alignment::Center);
        }
        line(&mut img, (x0, y0), (x1, y0), Pen::solid(INK));
        line(&mut img, (x0, y0), (x0, y1), Pen::solid(INK));
        for (v, label) in &self.marks {
            let mut a = x0;
            while a < x1 {
                line(&mut img, (a, py(*v)), ((a + 6.0).min(x1), py(*v)), Pen::solid(MARK));
                a += 12.0;
            }
            // The name goes to the end the legend leaves free.
            let (end, align) = match self.legend {
                Corner::TopLeft => (x1 - 4.0, Alignment::Right),
                Corner::TopRight | Corner::BottomRight => (x0 + 4.0, Alignment::Left),
            };
            text(&mut img, label, (end, py(*v) - 8.0), small, align);
        }
        for s in &self.series {
            let pts: Vec<Option<(f32, f32)>> = s
                .points
                .iter()
                .map(|&(a, b)| (a.is_finite() && b.is_finite()).then(|| (px(a), py(b))))
                .collect();
            if s.dots {
                for &(a, b) in pts.iter().flatten() {
                    dot(&mut img, (a, b), s.pen);
                }
            } else {
                for pair in pts.windows(2) {
                    if let [Some(a), Some(b)] = pair {
                        line(&mut img, *a, *b, s.pen);
                    }
                }
            }
        }
        text(&mut img, &self.title, (w / 2.0, 12.0), &FONT_7X13_BOLD, Alignment::Center);
        text(&mut img, &self.y_name, (8.0, TOP - 14.0), small, Alignment::Left);
        text(&mut img, &self.x_name, ((x0 + x1) / 2.0, h - 10.0), small, Alignment::Center);
        self.draw_legend(&mut img, (x0, x1, y0, y1));
        img
    }

    /// A white box with a swatch and the name of every named series.
    fn draw_legend(&self, img: &mut RgbImage, (x0, x1, y0, y1): (f32, f32, f32, f32)) {
        let named: Vec<&Series> = self.series.iter().filter(|s| !s.name.is_empty()).collect();
        if named.is_empty() {
            return;
        }
        let chars = named.iter().map(|s| s.name.chars().count()).max().unwrap_or(0) as f32;
        let (bw, bh) = (8.0 + 20.0 + 6.0 * chars + 8.0, 6.0 + 12.0 * named.len() as f32);
        let left = match self.legend {
            Corner::TopLeft => x0 + 8.0,
            Corner::TopRight | Corner::BottomRight => x1 - 8.0 - bw,
        };
        let top = match self.legend {
            Corner::TopLeft | Corner::TopRight => y1 + 8.0,
            Corner::BottomRight => y0 - 8.0 - bh,
        };
        for r in 0..bh as i64 {
            let yy = top + r as f32;
            line(img, (left, yy), (left + bw, yy), Pen::solid([255, 255, 255]));
        }
        let frame = Pen::solid([180, 180, 180]);
        line(img, (left, top), (left + bw, top), frame);
        line(img, (left, top + bh), (left + bw, top + bh), frame);
        line(img, (left, top), (left, top + bh), frame);
        line(img, (left + bw, top), (left + bw, top + bh), frame);
        for (k, s) in named.iter().enumerate() {
            let yy = top + 9.0 + 12.0 * k as f32;
            if s.dots {
                dot(img, (left + 18.0, yy), s.pen);
            } else {
                line(img, (left + 8.0, yy), (left + 26.0, yy), Pen { width: s.pen.width.max(2), ..s.pen });
            }
            text(img, &s.name, (left + 32.0, yy), &FONT_6X10, Alignment::Left);
        }
    }
}

/// The range of the finite `values`, widened by 5 % of it on each side so that no curve
/// runs along the frame; `(0, 1)` without any finite value.
pub fn padded_range(values: impl IntoIterator<Item = f64>) -> (f64, f64) {
    let finite = values.into_iter().filter(|v| v.is_finite());
    let (lo, hi) = finite.fold((f64::MAX, f64::MIN), |(a, b), v| (a.min(v), b.max(v)));
    if lo <= hi { (lo - 0.05 * (hi - lo), hi + 0.05 * (hi - lo)) } else { (0.0, 1.0) }
}

/// A 5x5 square centred on `at`.
fn dot(img: &mut RgbImage, at: (f32, f32), pen: Pen) {
    let corner = (at.0 - 2.0, at.1 - 2.0);
    line(img, corner, corner, Pen { width: 5, ..pen });
}

/// Ticks at round steps (1, 2 or 5 times a power of ten, at most nine of them) inside
/// `[lo, hi]`, each with its label: as many decimals as the step needs, and k or M for
/// thousands and millions.
fn ticks(lo: f64, hi: f64) -> Vec<(f64, String)> {
    if !(lo.is_finite() && hi.is_finite() && hi > lo) {
        return Vec::new();
    }
    let rough = (hi - lo) / 5.0;
    let power = 10f64.powf(rough.log10().floor());
    let step = [1.0, 2.0, 5.0, 10.0, 20.0, 50.0]
        .into_iter()
        .map(|m| m * power)
        .find(|s| (hi - lo) / s <= 8.0)
        .unwrap_or(100.0 * power);
    let top = hi.abs().max(lo.abs());
    let (scale, suffix) = match top {
        t if t >= 1e6 => (1e6, "M"),
        t if t >= 1e4 => (1e3, "k"),
        _ => (1.0, ""),
    };
    let decimals = (-(step / scale).log10().floor()).max(0.0) as usize;
    let first = (lo / step).ceil() as i64;
    let last = (hi / step).floor() as i64;
    (first..=last)
        .map(|k| {
            let v = k as f64 * step;
            // Round-off must not print "-0" or "0.30000000000000004".
            let shown = ((v / scale) * 10f64.powi(decimals as i32)).round() / 10f64.powi(decimals as i32);
            if shown == 0.0 {
                return (v, format!("{:.decimals$}", 0.0));
            }
            (v, format!("{shown:.decimals$}{suffix}"))
        })
        .collect()
}

/// `s` in `font`, in the ink colour, its vertical middle at `at.1`, aligned at `at.0`.
fn text(img: &mut RgbImage, s: &str, at: (f32, f32), font: &MonoFont<'_>, align: Alignment) {
    if s.is_empty() {
        return;
    }
    let style = MonoTextStyle::new(font, Rgb888::new(INK[0], INK[1], INK[2]));
    let layout = TextStyleBuilder::new().alignment(align).baseline(Baseline::Middle).build();
    let at = Point::new(at.0.round() as i32, at.1.round() as i32);
    // Drawing into an image cannot fail: the canvas's error type is uninhabited.
    let Ok(_) = Text::with_text_style(s, at, style, layout).draw(&mut Canvas(img));
}

/// An RGB image as an embedded-graphics target; pixels outside it are dropped.
struct Canvas<'a>(&'a mut RgbImage);

impl OriginDimensions for Canvas<'_> {
    fn size(&self) -> Size {
        Size::new(self.0.width(), self.0.height())
    }
}

impl DrawTarget for Canvas<'_> {
    type Color = Rgb888;
    type Error = core::convert::Infallible;

    fn draw_iter<I: IntoIterator<Item = Pixel<Rgb888>>>(&mut self, pixels: I) -> Result<(), Self::Error> {
        for Pixel(p, c) in pixels {
            if let (Ok(x), Ok(y)) = (u32::try_from(p.x), u32::try_from(p.y))
                && x < self.0.width()
                && y < self.0.height()
            {
                self.0.put_pixel(x, y, Rgb([c.r(), c.g(), c.b()]));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ink_in(img: &RgbImage, xs: std::ops::Range<u32>, ys: std::ops::Range<u32>) -> usize {
        ys.flat_map(|y| xs.clone().map(move |x| (x, y)))
            .filter(|&(x, y)| img.get_pixel(x, y).0 == INK)
            .count()
    }

    #[test]
    fn ticks_are_round_and_labelled_with_the_decimals_they_need() {
        let labels = |lo, hi| ticks(lo, hi).into_iter().map(|t| t.1).collect::<Vec<_>>();
        assert_eq!(labels(0.0, 1.0), ["0.0", "0.2", "0.4", "0.6", "0.8", "1.0"]);
        assert_eq!(labels(0.83, 1.41), ["0.9", "1.0", "1.1", "1.2", "1.3", "1.4"]);
        assert_eq!(labels(0.0, 14.3), ["0", "2", "4", "6", "8", "10", "12", "14"]);
        assert_eq!(labels(-0.25, 0.25), ["-0.2", "-0.1", "0.0", "0.1", "0.2"]);
        assert_eq!(labels(0.0, 350_000.0), ["0", "50k", "100k", "150k", "200k", "250k", "300k", "350k"]);
        assert_eq!(labels(1.0e8, 4.2e8), ["100M", "150M", "200M", "250M", "300M", "350M", "400M"]);
        assert_eq!(labels(1.0e6, 1.5e6), ["1.0M", "1.1M", "1.2M", "1.3M", "1.4M", "1.5M"]);
        assert!(ticks(1.0, 1.0).is_empty() && ticks(f64::NAN, 1.0).is_empty());
    }

    #[test]
    fn the_padded_range_skips_non_finite_values() {
        assert_eq!(padded_range([1.0, f64::NAN, 3.0, f64::INFINITY]), (0.9, 3.1));
        assert_eq!(padded_range([2.0]), (2.0, 2.0));
        assert_eq!(padded_range([f64::NAN]), (0.0, 1.0));
    }

    #[test]
    fn a_plot_maps_data_to_pixels_and_breaks_at_nan() {
        // 200x200: x 0..1 → pixels 64..176, y 0..1 → 160..40.
        let red = Pen::solid([255, 0, 0]);
        let mut p = Plot::new("", "", "", (0.0, 1.0), (0.0, 1.0));
        p.series.push(Series::line("", vec![(0.0, 0.5), (1.0, 0.5), (f64::NAN, 0.0)], red));
        let img = p.render((200, 200));
        assert_eq!(img.get_pixel(120, 100).0, [255, 0, 0]);
        assert_eq!(img.get_pixel(121, 95).0, [255, 255, 255]);
        p.series = vec![Series::dots("", vec![(0.5, 1.0)], red)];
        p.marks = vec![(0.0, String::new())];
        let img = p.render((200, 200));
        assert_eq!(img.get_pixel(120, 40).0, [255, 0, 0]);
        assert_eq!(img.get_pixel(66, 160).0, MARK);
    }

    #[test]
    fn the_text_lands_where_it_is_named() {
        let mut p = Plot::new("", "", "", (0.0, 1.0), (0.0, 1.0));
        let bare = p.render((400, 300));
        // Without names only the tick labels are text: left of the axis and under it.
        assert_eq!(ink_in(&bare, 0..400, 0..30), 0);
        assert_eq!(ink_in(&bare, 0..400, 280..300), 0);
        assert!(ink_in(&bare, 0..60, 40..262) > 0);
        assert!(ink_in(&bare, 60..400, 262..280) > 0);
        p.title = "title".into();
        p.x_name = "recall".into();
        p.y_name = "precision".into();
        let named = p.render((400, 300));
        assert!(ink_in(&named, 150..250, 0..20) > 0, "title");
        assert!(ink_in(&named, 150..250, 280..300) > 0, "x name");
        assert!(ink_in(&named, 0..70, 20..32) > 0, "y name");
        // The legend: a named series puts its name in the top-right corner.
        p.series.push(Series::line("sAP10", vec![], Pen::solid([0, 0, 255])));
        let legend = p.render((400, 300));
        assert!(ink_in(&legend, 300..376, 40..70) > ink_in(&named, 300..376, 40..70));
        assert!(legend.pixels().any(|px| px.0 == [0, 0, 255]));
    }

    #[test]
    fn degenerate_sizes_and_ranges_draw_without_panicking() {
        let mut p = Plot::new("a title longer than the image", "x", "y", (1.0, 1.0), (f64::NAN, 2.0));
        p.series.push(Series::line("s", vec![(0.0, 0.0), (1e300, -1e300)], Pen::solid([1, 2, 3])));
        for size in [(1, 1), (10, 300), (300, 10)] {
            let img = p.render(size);
            assert_eq!((img.width(), img.height()), size);
        }
    }
}
