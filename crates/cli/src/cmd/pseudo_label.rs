//! `milsd pseudo-label`.

use super::detect::{Detector, lsd_segments};
use super::{NamedPhoto, model_bytes, named_photos, parse_model};
use anyhow::{Context, Result, bail};
use image::GrayImage;
use milsd_core::DecodeOptions;
use milsd_data::Line;
use milsd_data::detector::decode_options;
use milsd_data::preprocess::{load_image, to_gray};
use milsd_data::pseudo::fuse::{Fusion, MAX_VIEWS, fuse};
use milsd_data::pseudo::{observe, photo_seed, warps};
use milsd_eval::PredEntry;
use serde::{Deserialize, Serialize};
use std::io::{BufRead, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

/// Label unlabelled photos with a teacher under homographic adaptation, as an L-CNN
/// dataset that `milsd train --pseudo DIR` reads: DIR/images (copies, named after their
/// path), DIR/train.json and DIR/heldout.json (lines in pixels, with the share of the
/// views that agree on each as "scores", so either file is also a prediction file for
/// `milsd eval`). Resumable: run the same command again to continue.
///
/// Examples:
///   milsd pseudo-label ../shared/data/unlabelled --out pseudo/ --heldout Kitchen_ --heldout Seq05VD
///   milsd pseudo-label photos/ --out pseudo-model/ --teacher model --tta --views 8
///   milsd pseudo-label photos/ --out pseudo-both/ --teacher lsd --teacher model
#[derive(clap::Args)]
#[command(verbatim_doc_comment)]
pub struct Args {
    /// Image files or directories (walked for jpg, png, bmp, pgm).
    #[arg(required = true)]
    inputs: Vec<PathBuf>,
    /// Output directory (a new one, or one this command wrote, to resume it).
    #[arg(long)]
    out: PathBuf,
    /// Teacher detectors; several (repeat the option) vote together, each in every view.
    #[arg(long, value_enum, default_values_t = [Teacher::Lsd])]
    teacher: Vec<Teacher>,
    /// Views per photo: the photo, its mirror image and random homographic warps
    /// (1: the teacher on the photo alone, fragments still fused).
    #[arg(long, default_value_t = 16, value_parser = clap::value_parser!(u32).range(1..=32))]
    views: u32,
    /// Keep the parts of lines that at least this share of the views seeing them found.
    #[arg(long, default_value_t = 0.5)]
    agree: f32,
    /// Model of the `model` teacher (default: the embedded model).
    #[arg(long)]
    model: Option<PathBuf>,
    /// The `model` teacher runs with four-view flip TTA.
    #[arg(long)]
    tta: bool,
    /// The `model` teacher re-scores with its model's LoI verifier.
    #[arg(long)]
    verify: bool,
    /// The `model` teacher's score threshold in each view.
    #[arg(long, default_value_t = 0.25)]
    threshold: f32,
    /// Photos whose name (path below the input, `/` as `__`) contains this text go to
    /// heldout.json instead of train.json (a scene, class or sequence; repeatable).
    #[arg(long)]
    heldout: Vec<String>,
    /// Seed of the warps.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Worker threads (default: the machine's cores).
    #[arg(long)]
    threads: Option<usize>,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
enum Teacher {
    /// The classical LSD (lsdetect), at full resolution.
    Lsd,
    /// The int8 model (`--model`, `--tta`, `--verify`, `--threshold`).
    Model,
}

/// The settings that decide the labels; a resumed run must have the same.
#[derive(Serialize, Deserialize, PartialEq, Debug)]
struct Settings {
    teachers: Vec<Teacher>,
    views: u32,
    agree: f32,
    model: Option<String>,
    tta: bool,
    verify: bool,
    threshold: f32,
    heldout: Vec<String>,
    seed: u64,
}

/// One labelled photo: its entry of train.json or heldout.json (the prediction layout:
/// lines and their scores), where it goes, and what it cost.
#[derive(Serialize, Deserialize)]
struct Entry {
    #[serde(flatten)]
    labels: PredEntry,
    heldout: bool,
    /// Teacher seconds for this photo (all views).
    seconds: f64,
}

/// The fused lines of one photo, best first, and its teacher time.
fn label(
    a: &Args,
    gray: &GrayImage,
    name: &str,
    detector: &mut Option<Detector<'_>>,
) -> Result<(Vec<(Line, f32)>, f64)> {
    let (w, h) = (gray.width(), gray.height());
    let hs = warps(w, h, a.views as usize, photo_seed(a.seed, name));
    let t0 = Instant::now();
    let mut views = Vec::new();
    for teacher in &a.teacher {
        views.extend(observe(gray, &hs, |img: &GrayImage| -> Result<Vec<Line>> {
            match teacher {
                Teacher::Lsd => Ok(lsd_segments(img)?.iter().map(|s| [s.x1, s.y1, s.x2, s.y2]).collect()),
                Teacher::Model => {
                    let d = detector.as_mut().context("model teacher without a model")?;
                    let found = d.detect_gray(img).map_err(|e| anyhow::anyhow!("{e}"))?;
                    Ok(found.segments.iter().map(|s| [s[0], s[1], s[2], s[3]]).collect())
                }
            }
        })?);
    }
    let fusion = Fusion { agree: a.agree, min_len: w.max(h) as f32 / 80.0, ..Fusion::default() };
    let lines = fuse(&views, w, h, &fusion).into_iter().map(|v| (v.line, v.score)).collect();
    Ok((lines, t0.elapsed().as_secs_f64()))
}

/// Label one photo and copy it into the dataset.
fn process(
    a: &Args,
    photo: &NamedPhoto,
    images: &Path,
    detector: &mut Option<Detector<'_>>,
) -> Result<Entry> {
    let img = load_image(&photo.path)?;
    let gray = to_gray(&img);
    let (lines, seconds) = label(a, &gray, &photo.name, detector)?;
    let dst = images.join(&photo.name);
    std::fs::copy(&photo.path, &dst).with_context(|| format!("{}: cannot write", dst.display()))?;
    Ok(Entry {
        labels: PredEntry {
            filename: photo.name.clone(),
            lines: lines.iter().map(|(l, _)| l.map(|v| v as f64)).collect(),
            scores: lines.iter().map(|(_, s)| *s as f64).collect(),
            width: gray.width(),
            height: gray.height(),
        },
        heldout: a.heldout.iter().any(|k| photo.name.contains(k.as_str())),
        seconds,
    })
}

/// The settings of a new run are written; those of an existing one must match.
fn start_or_resume(a: &Args) -> Result<Vec<Entry>> {
    let settings = Settings {
        teachers: a.teacher.clone(),
        views: a.views,
        agree: a.agree,
        model: a.model.as_ref().map(|p| p.display().to_string()),
        tta: a.tta,
        verify: a.verify,
        threshold: a.threshold,
        heldout: a.heldout.clone(),
        seed: a.seed,
    };
    let config = a.out.join("pseudo-label.json");
    if config.exists() {
        let text =
            std::fs::read_to_string(&config).with_context(|| format!("{}: cannot read", config.display()))?;
        let stored: Settings =
            serde_json::from_str(&text).with_context(|| format!("{}: invalid settings", config.display()))?;
        if stored != settings {
            bail!(
                "{}: this dataset was labelled with other settings ({}); choose another --out",
                a.out.display(),
                config.display()
            );
        }
    } else if a.out.exists() && std::fs::read_dir(&a.out).map(|mut d| d.next().is_some()).unwrap_or(true) {
        bail!("{}: exists and is not a pseudo-label dataset; choose another --out", a.out.display());
    } else {
        std::fs::create_dir_all(a.out.join("images"))
            .with_context(|| format!("{}: cannot create", a.out.display()))?;
        std::fs::write(&config, serde_json::to_vec_pretty(&settings)?)
            .with_context(|| format!("{}: cannot write", config.display()))?;
    }
    // Entries done so far; a last line cut by an interruption is dropped (and redone).
    let done = a.out.join("progress.jsonl");
    let Ok(file) = std::fs::File::open(&done) else { return Ok(Vec::new()) };
    Ok(std::io::BufReader::new(file)
        .lines()
        .map_while(Result::ok)
        .filter_map(|l| serde_json::from_str(&l).ok())
        .collect())
}

/// Run `milsd pseudo-label`.
pub fn run(a: Args) -> Result<()> {
    if !(a.agree > 0.0 && a.agree <= 1.0) {
        bail!("--agree must be a share in (0, 1]");
    }
    if !(0.0..=1.0).contains(&a.threshold) {
        bail!("--threshold must be a probability in [0, 1]");
    }
    if a.teacher.len() * a.views as usize > MAX_VIEWS {
        bail!("--views × teachers must be at most {MAX_VIEWS}");
    }
    let all = named_photos(&a.inputs)?;
    let bytes = model_bytes(a.model.as_deref())?;
    let model = parse_model(&bytes, a.model.as_deref())?;
    // The `model` teacher decodes as `milsd detect` does (its top 300 at --threshold).
    let top_k = DecodeOptions::default().top_k;
    let teacher_opts = decode_options(&model, DecodeOptions::for_model(&model), a.verify, a.threshold, top_k)
        .context("--verify: the model has no LoI verifier section")?;
    // Only with the inputs and the model checked is the output directory made.
    let mut entries = start_or_resume(&a)?;
    let done: std::collections::HashSet<String> = entries.iter().map(|e| e.labels.filename.clone()).collect();
    let todo: Vec<&NamedPhoto> = all.iter().filter(|p| !done.contains(&p.name)).collect();
    let images = a.out.join("images");
    let progress = a.out.join("progress.jsonl");
    let mut log = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&progress)
        .with_context(|| format!("{}: cannot open", progress.display()))?;
    let bar = indicatif::ProgressBar::new(all.len() as u64);
    bar.set_position(done.len() as u64);
    let next = AtomicUsize::new(0);
    let threads =
        a.threads.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get())).max(1);
    let (tx, rx) = std::sync::mpsc::channel::<(usize, Result<Entry>)>();
    let mut failed = 0usize;
    std::thread::scope(|s| -> Result<()> {
        for _ in 0..threads {
            let (tx, next, todo, model, images, a) = (tx.clone(), &next, &todo, &model, &images, &a);
            s.spawn(move || {
                // Each worker has its own buffers.
                let mut detector = a
                    .teacher
                    .contains(&Teacher::Model)
                    .then(|| Detector::new(model.clone(), a.tta, teacher_opts).keep(a.threshold, top_k));
                loop {
                    let i = next.fetch_add(1, Ordering::Relaxed);
                    let Some(p) = todo.get(i) else { break };
                    if tx.send((i, process(a, p, images, &mut detector))).is_err() {
                        break;
                    }
                }
            });
        }
        drop(tx);
        for (i, result) in rx {
            match result {
                Ok(e) => {
                    writeln!(log, "{}", serde_json::to_string(&e)?)
                        .with_context(|| format!("{}: cannot write", progress.display()))?;
                    entries.push(e);
                }
                Err(e) => {
                    bar.suspend(|| {
                        eprintln!(
                            "error: {}: {}",
                            todo[i].path.display(),
                            format!("{e:#}").replace('\n', " ")
                        )
                    });
                    failed += 1;
                }
            }
            bar.inc(1);
        }
        Ok(())
    })?;
    bar.finish_and_clear();
    write_dataset(&a.out, entries)?;
    if failed > 0 {
        bail!(
            "{failed} of {} photos could not be labelled (each named above); run again to retry them",
            all.len()
        );
    }
    Ok(())
}

/// train.json and heldout.json from the entries, sorted by name (the same labels give
/// the same bytes, however the run was split); a summary on stderr.
fn write_dataset(out: &Path, mut entries: Vec<Entry>) -> Result<()> {
    entries.sort_by(|p, q| p.labels.filename.cmp(&q.labels.filename));
    entries.dedup_by(|p, q| p.labels.filename == q.labels.filename);
    for (name, held) in [("train.json", false), ("heldout.json", true)] {
        let part: Vec<&PredEntry> = entries.iter().filter(|e| e.heldout == held).map(|e| &e.labels).collect();
        let p = out.join(name);
        std::fs::write(&p, serde_json::to_vec(&part)?)
            .with_context(|| format!("{}: cannot write", p.display()))?;
    }
    let held = entries.iter().filter(|e| e.heldout).count();
    let lines: usize = entries.iter().map(|e| e.labels.lines.len()).sum();
    let seconds: f64 = entries.iter().map(|e| e.seconds).sum();
    eprintln!(
        "{} photos ({} held out), {lines} lines, {seconds:.0} s of teacher time; wrote {}",
        entries.len(),
        held,
        out.display()
    );
    Ok(())
}
