//! `milsd detect`.

use super::{check_writable, collect_images, model_bytes, parse_model};
use anyhow::{Context, Result, bail};
use image::{DynamicImage, RgbImage};
use milsd_core::{DecodeOptions, Model};
pub use milsd_data::detector::Detector;
use milsd_data::draw::{Pen, line};
use milsd_data::preprocess::{Decoded, decode_image, to_gray};
use serde::Serialize;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Detect line segments in images with the embedded model (or --model), or with LSD.
///
/// Examples:
///   milsd detect photo.jpg                         one JSON line on stdout
///   milsd detect photo.jpg --format png --out seen.png
///   milsd detect photos/ --format svg --out drawn/   one SVG per image
///   milsd detect york/images --format lcnn --out pred.json
///   milsd detect photo.jpg --method lsd            the classical LSD baseline
///   milsd detect photo.jpg --tta --threshold 0.4
///   milsd detect york/images --format html --gt york/manhattan.json --out report.html
#[derive(clap::Args)]
#[command(verbatim_doc_comment)]
pub struct Args {
    /// Image files or directories (walked for jpg, png, bmp, pgm).
    #[arg(required = true)]
    inputs: Vec<PathBuf>,
    /// A .milsd model file (default: the embedded W=1 v6 int8 model).
    #[arg(long)]
    model: Option<PathBuf>,
    /// Detector: the learned int8 model, or the classical LSD (lsdetect crate).
    #[arg(long, value_enum, default_value = "milsd")]
    method: Method,
    /// Four-view flip test-time augmentation (4x the inference time).
    #[arg(long)]
    tta: bool,
    /// Re-score the best candidates with the model's LoI verifier section (see
    /// `milsd train-verifier`); --threshold then applies to verifier × length prior ×
    /// center score.
    #[arg(long)]
    verify: bool,
    /// Minimum final score (a probability). Default 0.25, 0.01 with --format lcnn
    /// (evaluation wants the whole ranking), 0.05 with --format html (its slider hides
    /// the segments below the score it is set to).
    #[arg(long)]
    threshold: Option<f32>,
    /// Most segments per image (best first), 1 to 16384 (the cells of the 128² grid). A
    /// model that links pieces ranks a third more peaks to fill them.
    #[arg(long, default_value_t = 300, value_parser = super::parse_top_k)]
    top_k: usize,
    /// Output: json (JSON Lines, one object per image), lcnn (prediction file for
    /// `milsd eval`), svg or png (segments drawn over the image, score as opacity), html
    /// (one self-contained page: every image with its segments and a score slider).
    #[arg(long, value_enum, default_value = "json")]
    format: Format,
    /// Output file (json, lcnn; svg/png for one image) or directory (svg/png for several).
    /// json goes to stdout without it.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Overwrite existing output files.
    #[arg(long)]
    force: bool,
    /// With --format html: ground truth (an L-CNN label file, images matched by file
    /// name) drawn beside each image's prediction.
    #[arg(long)]
    gt: Option<PathBuf>,
    /// Place each segment at its peak cell's centre (no parabolic sub-pixel refinement).
    #[arg(long)]
    no_subpixel: bool,
    /// Remove near-duplicate segments (squared endpoint distance below this, in the 128 grid).
    #[arg(long)]
    dedup: Option<f32>,
    /// Do not link collinear pieces into whole lines (a model trained on piece targets
    /// links them by default; the raw pieces are what it predicts).
    #[arg(long)]
    no_link: bool,
    /// Detect on the partial decode of a truncated JPEG (with a warning, and
    /// `"partial": true` in its JSON record) instead of reporting it as an error.
    #[arg(long)]
    allow_partial: bool,
}

#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum Method {
    Milsd,
    Lsd,
}

#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum Format {
    Json,
    Lcnn,
    Svg,
    Png,
    Html,
}

/// A segment in image pixels.
#[derive(Serialize, Clone, Copy)]
pub struct Seg {
    /// First endpoint x.
    pub x1: f32,
    /// First endpoint y.
    pub y1: f32,
    /// Second endpoint x.
    pub x2: f32,
    /// Second endpoint y.
    pub y2: f32,
    /// Score in [0, 1].
    pub score: f32,
}

#[derive(Serialize)]
struct Ms {
    preprocess: f64,
    inference: f64,
    decode: f64,
}

#[derive(Serialize)]
struct Record {
    image: String,
    width: u32,
    height: u32,
    model: String,
    /// Only with `--allow-partial`, for a truncated file.
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    partial: bool,
    segments: Vec<Seg>,
    ms: Ms,
}

/// Run the classical LSD on the full-resolution grayscale image. Score `n / (n + 1)` with
/// `n = −log NFA` as lsdetect reports it (`log_nfa`, positive for every accepted
/// segment): monotone in the detector's own confidence and, unlike `1 / (1 + NFA)`, not
/// saturated to 1.0 in f32 for strong lines (ties would scramble the sAP ranking).
/// `bench/opencv_lsd.py` scores OpenCV's LSD the same way.
pub fn lsd_segments(gray: &image::GrayImage) -> Result<Vec<Seg>> {
    let segs =
        lsdetect::detect(gray.as_raw(), gray.width() as usize, gray.height() as usize, lsdetect::SCALE)
            .map_err(|e| anyhow::anyhow!("LSD: {e:?}"))?;
    Ok(segs
        .iter()
        .map(|s| Seg {
            x1: s.x1 as f32,
            y1: s.y1 as f32,
            x2: s.x2 as f32,
            y2: s.y2 as f32,
            score: {
                let n = s.log_nfa.max(0.0);
                (n / (n + 1.0)) as f32
            },
        })
        .collect())
}

fn draw_png(img: &DynamicImage, segs: &[Seg], path: &Path) -> Result<()> {
    let mut rgb: RgbImage = img.to_rgb8();
    for s in segs {
        let pen = Pen { colour: [255, 40, 200], alpha: s.score.clamp(0.15, 1.0), width: 2 };
        line(&mut rgb, (s.x1, s.y1), (s.x2, s.y2), pen);
    }
    rgb.save(path).with_context(|| format!("{}: cannot write PNG", path.display()))
}

fn write_svg(img_path: &Path, w: u32, h: u32, segs: &[Seg], path: &Path) -> Result<()> {
    let url = super::report::data_url(img_path)?;
    let mut s = format!(
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{w}\" height=\"{h}\" viewBox=\"0 0 {w} {h}\">\n\
         <image width=\"{w}\" height=\"{h}\" href=\"{url}\"/>\n"
    );
    for g in segs {
        s.push_str(&format!(
            "<line x1=\"{:.2}\" y1=\"{:.2}\" x2=\"{:.2}\" y2=\"{:.2}\" stroke=\"#ff28c8\" stroke-width=\"2\" stroke-opacity=\"{:.3}\"/>\n",
            g.x1, g.y1, g.x2, g.y2, g.score.clamp(0.15, 1.0)
        ));
    }
    s.push_str("</svg>\n");
    std::fs::write(path, s).with_context(|| format!("{}: cannot write SVG", path.display()))
}

/// Run `milsd detect`: every image is processed; one that cannot be read is reported
/// on stderr, the others go on, and the run fails at the end naming how many failed.
pub fn run(a: Args) -> Result<()> {
    let threshold = checked_threshold(&a)?;
    let gt = a.gt.as_deref().map(super::report::read_gt).transpose()?;
    let images = collect_images(&a.inputs)?;
    let outputs = output_paths(&a, &images)?;
    let bytes = model_bytes(a.model.as_deref())?;
    let model = parse_model(&bytes, a.model.as_deref())?;
    let model_name = match a.method {
        Method::Lsd => "lsd".to_string(),
        Method::Milsd => model.name().to_string(),
    };
    let opts = decode_options(&a, &model, threshold)?;
    let mut detector = Detector::new(model.clone(), a.tta, opts).keep(threshold, a.top_k);
    let bar = if images.len() > 8 {
        indicatif::ProgressBar::new(images.len() as u64)
    } else {
        indicatif::ProgressBar::hidden()
    };
    let mut sink = Sink::new(&a, model_name, gt)?;
    let mut failed = 0usize;
    for (path, out) in images.iter().zip(&outputs) {
        match detect_image(&a, &mut detector, path, threshold) {
            Ok(found) => {
                if found.partial {
                    bar.suspend(|| {
                        eprintln!(
                            "warning: {}: truncated JPEG, detected on its partial decode",
                            path.display()
                        )
                    });
                }
                if !sink.add(path, out.as_deref(), found)? {
                    return Ok(());
                }
            }
            // One image: its error is the run's.
            Err(e) if images.len() == 1 => return Err(e),
            Err(e) => {
                bar.suspend(|| eprintln!("error: {}", format!("{e:#}").replace('\n', " ")));
                failed += 1;
            }
        }
        bar.inc(1);
    }
    bar.finish_and_clear();
    sink.finish(threshold)?;
    if failed > 0 {
        bail!("{failed} of {} images could not be read (each named above)", images.len());
    }
    Ok(())
}

/// The final score threshold (the format's default unless given), with the options
/// that depend on it checked before any work.
fn checked_threshold(a: &Args) -> Result<f32> {
    let threshold = a.threshold.unwrap_or(match a.format {
        Format::Lcnn => 0.01,
        Format::Html => 0.05,
        _ => 0.25,
    });
    if a.gt.is_some() && a.format != Format::Html {
        bail!("--gt draws ground truth in the html report: it needs --format html");
    }
    if !(0.0..=1.0).contains(&threshold) {
        bail!("--threshold must be a probability in [0, 1]");
    }
    if a.dedup.is_some_and(|d| !(d.is_finite() && d >= 0.0)) {
        bail!("--dedup must be a squared distance, finite and at least 0");
    }
    Ok(threshold)
}

/// Where the detections of a run go, by `--format`: a JSON line per image as it is
/// done, a drawn image per input, or one L-CNN file or HTML page at the end.
struct Sink<'a> {
    args: &'a Args,
    model_name: String,
    gt: Option<Vec<milsd_eval::GtEntry>>,
    json: Box<dyn Write>,
    lcnn: Vec<milsd_eval::PredEntry>,
    pages: Vec<super::report::Page>,
}

impl<'a> Sink<'a> {
    fn new(args: &'a Args, model_name: String, gt: Option<Vec<milsd_eval::GtEntry>>) -> Result<Self> {
        let json: Box<dyn Write> = match (args.format, &args.out) {
            (Format::Json, Some(p)) => {
                Box::new(std::fs::File::create(p).with_context(|| format!("{}: cannot create", p.display()))?)
            }
            _ => Box::new(std::io::stdout().lock()),
        };
        Ok(Sink { args, model_name, gt, json, lcnn: Vec::new(), pages: Vec::new() })
    }

    /// One image's detections; `out` is its drawn image's path (png/svg). `false` when
    /// the JSON stream's reader has gone (a closed pipe: the run ends quietly).
    fn add(&mut self, path: &Path, out: Option<&Path>, found: Found) -> Result<bool> {
        let (w, h) = (found.image.width(), found.image.height());
        match self.args.format {
            Format::Json => {
                let rec = Record {
                    image: path.display().to_string(),
                    width: w,
                    height: h,
                    model: self.model_name.clone(),
                    partial: found.partial,
                    segments: found.segments,
                    ms: found.ms,
                };
                if let Err(e) = writeln!(self.json, "{}", serde_json::to_string(&rec)?) {
                    return super::quiet_on_closed_pipe(e).map(|()| false);
                }
            }
            Format::Lcnn => self.lcnn.push(milsd_eval::PredEntry {
                filename: path.file_name().and_then(|n| n.to_str()).unwrap_or_default().to_string(),
                lines: found.segments.iter().map(|s| [s.x1, s.y1, s.x2, s.y2].map(|v| v as f64)).collect(),
                scores: found.segments.iter().map(|s| s.score as f64).collect(),
                width: w,
                height: h,
            }),
            Format::Html => self.pages.push(super::report::Page {
                gt: self.gt.as_ref().and_then(|g| super::report::gt_for(g, path, (w, h))),
                path: path.to_path_buf(),
                size: (w, h),
                segments: found.segments,
            }),
            Format::Png | Format::Svg => {
                // Every svg/png input was given an output path.
                let out = out.context("no output path for a drawn image")?;
                if self.args.format == Format::Png {
                    draw_png(&found.image, &found.segments, out)?
                } else {
                    write_svg(path, w, h, &found.segments, out)?
                }
            }
        }
        Ok(true)
    }

    /// Flush the JSON stream; write the L-CNN file or the HTML page.
    fn finish(mut self, threshold: f32) -> Result<()> {
        if let Err(e) = self.json.flush() {
            return super::quiet_on_closed_pipe(e);
        }
        match (self.args.format, &self.args.out) {
            (Format::Html, Some(p)) => {
                let start = threshold.max(0.25);
                std::fs::write(p, super::report::html(&self.model_name, &self.pages, start)?)
                    .with_context(|| format!("{}: cannot write", p.display()))?;
            }
            (Format::Lcnn, Some(p)) => {
                std::fs::write(p, serde_json::to_vec(&self.lcnn)?)
                    .with_context(|| format!("{}: cannot write", p.display()))?;
            }
            _ => {}
        }
        Ok(())
    }
}

/// The output file of every input (`None`: stdout), decided before anything is written.
fn output_paths(a: &Args, images: &[PathBuf]) -> Result<Vec<Option<PathBuf>>> {
    let several = images.len() > 1;
    let outputs: Vec<Option<PathBuf>> = match (a.format, &a.out) {
        (Format::Lcnn, None) => bail!("--format lcnn needs --out FILE"),
        (Format::Html, None) => bail!("--format html needs --out FILE"),
        (Format::Svg | Format::Png, None) => {
            bail!("--format svg/png needs --out (a file, or a directory for several images)")
        }
        (Format::Svg | Format::Png, Some(out)) if several || out.is_dir() => {
            let ext = if a.format == Format::Svg { "svg" } else { "png" };
            std::fs::create_dir_all(out)
                .with_context(|| format!("{}: cannot create directory", out.display()))?;
            let stem = |p: &Path| p.file_stem().and_then(|s| s.to_str()).unwrap_or("image").to_string();
            images.iter().map(|p| Some(out.join(format!("{}.{ext}", stem(p))))).collect()
        }
        (_, out) => vec![out.clone(); images.len()],
    };
    let mut seen = std::collections::HashSet::new();
    for p in outputs.iter().flatten() {
        if matches!(a.format, Format::Svg | Format::Png) && !seen.insert(p.clone()) {
            bail!("{}: two inputs would write the same output (same file name)", p.display());
        }
        check_writable(p, a.force)?;
    }
    Ok(outputs)
}

/// The decoder's options: with `--verify`, the verifier's candidates at the decoder's
/// own threshold (the final threshold applies to the re-scored segments).
fn decode_options(a: &Args, model: &Model<'_>, threshold: f32) -> Result<DecodeOptions> {
    let base = DecodeOptions {
        segment_nms: a.dedup,
        subpixel: !a.no_subpixel,
        link: model.links_pieces() && !a.no_link,
        ..Default::default()
    };
    let Some(opts) = milsd_data::detector::decode_options(model, base, a.verify, threshold, a.top_k) else {
        bail!(
            "--verify: model {} has no LoI verifier section (add one with `milsd train-verifier`)",
            a.model.as_deref().map_or_else(|| model.name().to_string(), |p| p.display().to_string())
        )
    };
    Ok(opts)
}

/// One image's detections in image pixels.
struct Found {
    image: DynamicImage,
    partial: bool,
    segments: Vec<Seg>,
    ms: Ms,
}

/// Decode `path` and detect its segments with the chosen method.
fn detect_image(a: &Args, detector: &mut Detector<'_>, path: &Path, threshold: f32) -> Result<Found> {
    let t0 = Instant::now();
    let Decoded { image, partial } = decode_image(path, a.allow_partial)?;
    let gray = to_gray(&image);
    let (segments, ms) = match a.method {
        Method::Milsd => {
            let decode = t0.elapsed().as_secs_f64() * 1e3;
            let found = detector.detect_gray(&gray).map_err(|e| anyhow::anyhow!("{e}"))?;
            let segs =
                found.segments.iter().map(|&[x1, y1, x2, y2, score]| Seg { x1, y1, x2, y2, score }).collect();
            let ms = Ms {
                preprocess: decode + found.preprocess_ms,
                inference: found.inference_ms,
                decode: found.decode_ms,
            };
            (segs, ms)
        }
        Method::Lsd => {
            let pre = t0.elapsed().as_secs_f64() * 1e3;
            let t1 = Instant::now();
            let mut segs = lsd_segments(&gray)?;
            segs.retain(|s| s.score >= threshold);
            segs.sort_by(|a, b| b.score.total_cmp(&a.score));
            segs.truncate(a.top_k);
            (segs, Ms { preprocess: pre, inference: t1.elapsed().as_secs_f64() * 1e3, decode: 0.0 })
        }
    };
    Ok(Found { image, partial, segments, ms })
}
