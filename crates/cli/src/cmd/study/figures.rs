//! `milsd study figures`: the qualitative figure and a contact sheet.
//!
//! - `figures.png`: per held-out image one row, the frame with its ground truth (green),
//!   then the detections (yellow, score at least 0.25) of the study's v1, v2 and v6 int8
//!   models (the float models of `study quant`, reused when it ran, exported by PTQ), of
//!   the v6 model with four-view TTA, and of the full pipeline: the climb's step 8 (its
//!   long-schedule model with TTA and the LoI verifier, reused when `study climb` ran);
//! - `contact.png`: the shipped default model's detections on the `--photos` given.

use super::climb::{long_schedule, verified};
use super::quant::REPRS;
use super::{Pipeline, Study, write};
use crate::cmd::{DEFAULT_MODEL, collect_images};
use crate::plot::save;
use anyhow::{Context, Result};
use image::imageops::{FilterType, resize};
use image::{GrayImage, Rgb, RgbImage};
use milsd_core::{DecodeOptions, Model, Segment};
use milsd_data::detector::{Detector, decode_options};
use milsd_data::draw::{Pen, line};
use milsd_data::preprocess::{load_image, to_gray};
use milsd_train::model::NetConfig;
use std::path::PathBuf;

/// Held-out images in the figure.
const ROWS: usize = 4;
/// Side of a figure tile: the 256² frame.
const TILE: u32 = 256;
/// A contact-sheet tile.
const THUMB: (u32, u32) = (320, 240);
/// Pixels between tiles.
const GAP: u32 = 4;
const GREEN: [u8; 3] = [40, 220, 60];
const YELLOW: [u8; 3] = [255, 210, 0];

/// A grayscale image as RGB, to draw on.
fn rgb(gray: &GrayImage) -> RgbImage {
    RgbImage::from_fn(gray.width(), gray.height(), |x, y| {
        let v = gray.get_pixel(x, y).0[0];
        Rgb([v, v, v])
    })
}

/// Draw segments `[x1, y1, x2, y2]` scaled by `k`.
fn draw(img: &mut RgbImage, segs: impl Iterator<Item = [f32; 4]>, k: f32, colour: [u8; 3]) {
    for s in segs {
        line(img, (s[0] * k, s[1] * k), (s[2] * k, s[3] * k), Pen { colour, alpha: 1.0, width: 2 });
    }
}

/// Tiles in a grid of `cols` columns on white.
fn sheet(tiles: &[RgbImage], cols: usize, (w, h): (u32, u32)) -> RgbImage {
    let cols = cols.max(1);
    let rows = tiles.len().div_ceil(cols).max(1);
    let size = |n: usize, t: u32| n as u32 * (t + GAP) + GAP;
    let mut out = RgbImage::from_pixel(size(cols, w), size(rows, h), Rgb([255, 255, 255]));
    for (i, t) in tiles.iter().enumerate() {
        let (x, y) = ((i % cols) as u32 * (w + GAP) + GAP, (i / cols) as u32 * (h + GAP) + GAP);
        image::imageops::overlay(&mut out, t, x as i64, y as i64);
    }
    out
}

fn drawn(segs: &[Segment]) -> impl Iterator<Item = [f32; 4]> + '_ {
    segs.iter().filter(|s| s.score >= 0.25).map(|s| [s.x1, s.y1, s.x2, s.y2])
}

/// Run the study: `photos` (files or directories) for the contact sheet, at most `count`.
pub fn run(study: &Study, photos: &[PathBuf], count: usize) -> Result<()> {
    // (column name, model bytes, how the engine runs it)
    let mut columns: Vec<(String, Vec<u8>, Pipeline)> = Vec::new();
    let tta = Pipeline { tta: true, ..Pipeline::default() };
    for repr in REPRS {
        let net = NetConfig::paper(1, repr);
        let name = format!("float-{}", repr.repr().name());
        let t = study.model(&name, study.recipe(net))?;
        let bytes = study.int8(&t)?;
        columns.push((format!("{} int8", repr.repr().name()), bytes.clone(), Pipeline::default()));
        if repr.repr().name() == "v6" {
            columns.push(("v6 int8 + TTA".into(), bytes, tta));
        }
    }
    let long = long_schedule(study)?;
    let full = verified(study, &long, &study.int8(&long)?)?;
    columns.push(("the full pipeline (the climb's step 8)".into(), full, Pipeline { verify: true, ..tta }));
    let mut detectors = Vec::new();
    for (_, bytes, p) in &columns {
        let model = Model::parse(bytes)?;
        let opts = decode_options(&model, DecodeOptions::default(), p.verify, 0.25, 300)
            .context("the climb's step 8 model has no LoI verifier")?;
        detectors.push(Detector::new(model, p.tta, opts).keep(0.25, 300));
    }
    let mut tiles = Vec::new();
    for f in study.eval.iter().take(ROWS) {
        let frame =
            GrayImage::from_raw(TILE, TILE, f.pixels.clone()).context("a held-out frame is not 256x256")?;
        let mut gt = rgb(&frame);
        draw(&mut gt, f.lines.iter().copied(), 2.0, GREEN);
        tiles.push(gt);
        for det in &mut detectors {
            let mut t = rgb(&frame);
            draw(&mut t, drawn(&det.run(&f.pixels)?.segments), 2.0, YELLOW);
            tiles.push(t);
        }
    }
    save(&study.path("figures.png"), &sheet(&tiles, columns.len() + 1, (TILE, TILE)))?;
    let mut contact = Vec::new();
    let images = if photos.is_empty() { Vec::new() } else { collect_images(photos)? };
    let mut det = Detector::new(Model::parse(DEFAULT_MODEL)?, false, DecodeOptions::default());
    for path in images.iter().take(count) {
        let gray = to_gray(&load_image(path)?);
        let found = det.detect_gray(&gray)?;
        let k = (THUMB.0 as f32 / gray.width() as f32).min(THUMB.1 as f32 / gray.height() as f32);
        let (w, h) = ((gray.width() as f32 * k) as u32, (gray.height() as f32 * k) as u32);
        let mut t = rgb(&resize(&gray, w.max(1), h.max(1), FilterType::Triangle));
        draw(
            &mut t,
            found.segments.iter().filter(|s| s[4] >= 0.25).map(|s| [s[0], s[1], s[2], s[3]]),
            k,
            YELLOW,
        );
        contact.push(t);
    }
    if !contact.is_empty() {
        save(&study.path("contact.png"), &sheet(&contact, contact.len().min(4), THUMB))?;
    }
    let names: Vec<&str> = columns.iter().map(|c| c.0.as_str()).collect();
    let md = format!(
        "# Figures\n\n\
         `figures.png`: one row per held-out image ({} of them), the 256² frame the models see. \
         Columns: ground truth (green), then detections scored at least 0.25 (yellow) of {}. \
         The first four are the study's float models (`study quant`), exported by PTQ to int8; \
         the last is the climb's step 8: its long-schedule model (int8 QAT) with four-view TTA \
         and the LoI verifier.\n\n\
         {}",
        study.eval.len().min(ROWS),
        names.join(", "),
        if contact.is_empty() {
            "No `--photos` given: no contact sheet.\n".to_string()
        } else {
            format!(
                "`contact.png`: the shipped default model's detections (score at least 0.25, yellow) \
                 on {} photos, in the order given (a directory's in file-name order):\n\n{}\n",
                contact.len(),
                images
                    .iter()
                    .take(count)
                    .map(|p| format!("- `{}`", p.display()))
                    .collect::<Vec<_>>()
                    .join("\n")
            )
        }
    );
    write(&study.path("figures.md"), md)?;
    eprintln!("wrote {}", study.path("figures.md").display());
    Ok(())
}
