//! `milsd study`: the paper's trade-off studies rerun on the user's data, one command each.
//!
//! Every model of a study trains on the same number of samples, in a directory of its
//! own under `OUT/models/` named by its recipe and the recipe's hash: a rerun of the
//! command resumes an interrupted model and reuses a finished one whose recipe (network,
//! schedule, data, seed) is unchanged, so only the scoring is repeated. Scores are on the
//! images held out of the training data (`--heldout`, the last of the labelled images),
//! never on a test split.

mod capacity;
mod climb;
mod figures;
mod frontier;
mod quant;
mod resolution;
mod table;

use super::train::{DataArgs, report_skipped, split_heldout};
use anyhow::{Context, Result, bail};
use milsd_core::{DecodeOptions, Model};
use milsd_data::detector::{Detector, decode_options};
use milsd_eval::{ImageEval, Summary, summary};
use milsd_train::data::{
    Frame, RealImage, TrainSet, load_real, real_frame, real_frame_sized, render_synth, render_synth_sized,
};
use milsd_train::evaluate::{image_eval, to_metric_space};
use milsd_train::model::{MilsdNet, NetConfig, ReprName};
use milsd_train::quant::{FakeQuant, QuantScheme};
use milsd_train::training::{Progress, Run, TrainConfig, heldout_frames, load_checkpoint};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

/// Rerun one of the paper's studies on your data: trains what it needs (resumable),
/// scores it on held-out images and writes Markdown and CSV tables and PNG plots.
///
/// Studies:
///   climb      the paper's climb at W=1 (v1, v2, v6, QAT, long schedule) and ours after
///              it (sub-pixel, TTA, LoI verifier, the long-lines model and, with
///              --pseudo, real photographs), with coverage (Q1) and noise suppression
///              (Q2) of each step
///   quant      v1, v2, v6 x {fp32, int8 PTQ, int8 QAT, int4 PTQ, int4 QAT} x {the paper's
///              per-tensor symmetric scheme, the deployed per-channel one}, and which
///              head map loses most at 4 bits
///   resolution input 128 to 384 px (--sides): sAP beside the exact plain and streamed
///              peaks, with the F746's 320 KB
///   capacity   widths 1, 2, 3, 4 (about 25k, 98k, 220k and 390k parameters; --widths):
///              held-out loss floor, sAP, the loss curves
///   frontier   accuracy against peak SRAM and MACs of every int8 model the studies in
///              --out trained, one view and with TTA (trains nothing)
///   figures    ground truth beside v1, v2, v6, v6 + TTA and the full pipeline (the
///              climb's step 8) on held-out images, and a contact sheet of the default
///              model on --photos
///
/// Examples:
///   milsd study quant --york ../shared/data/york-urban --out runs/study
///   milsd study capacity --york ../shared/data/york-urban --out runs/study --samples 102400
///   milsd study figures --york ../shared/data/york-urban --out runs/study --photos ../shared/data/photos
#[derive(clap::Args)]
#[command(verbatim_doc_comment)]
pub struct Args {
    /// Which study.
    #[arg(value_parser = ["climb", "quant", "resolution", "capacity", "frontier", "figures"])]
    name: String,
    /// Study directory: tables, plots, and the trained models under models/.
    #[arg(long)]
    out: PathBuf,
    #[command(flatten)]
    data: DataArgs,
    /// Training samples per model (every model of the study sees as many).
    #[arg(long, default_value_t = 51_200)]
    samples: usize,
    /// Samples per epoch: the checkpoint interval and a point of the loss curves.
    #[arg(long, default_value_t = 1024)]
    epoch_samples: usize,
    /// Labelled images held out of training for scoring, taken from the end.
    #[arg(long, default_value_t = 10)]
    heldout: usize,
    /// Synthetic scenes in the training mix.
    #[arg(long, default_value_t = 2000)]
    synth: usize,
    /// Batch size.
    #[arg(long, default_value_t = 16)]
    batch: usize,
    /// Seed of every model's initialisation and batches.
    #[arg(long, default_value_t = 42)]
    seed: u64,
    /// Input sides the resolution study trains (multiples of 4, 64 to 1024).
    #[arg(long, value_delimiter = ',', default_values_t = resolution::SIDES)]
    sides: Vec<usize>,
    /// Widths the capacity study trains.
    #[arg(long, value_delimiter = ',', default_values_t = capacity::WIDTHS)]
    widths: Vec<usize>,
    /// Share of the real samples that are --pseudo photos in the climb's photos step (the
    /// step runs only when --pseudo is given; every other model trains without them).
    #[arg(long, default_value_t = 0.3)]
    pseudo_fraction: f64,
    /// Photos (files or directories) for the contact sheet of `figures`.
    #[arg(long, num_args = 1..)]
    photos: Vec<PathBuf>,
    /// Most photos on the contact sheet (in the order given, a directory's in file-name order).
    #[arg(long, default_value_t = 16)]
    contact: usize,
}

/// A model trained (or reused) for a study.
pub struct Trained {
    /// Its run directory.
    pub dir: PathBuf,
    /// Its recipe.
    pub config: TrainConfig,
    /// The network in inference mode.
    pub model: MilsdNet,
    /// Its QAT ranges, when it was trained with fake quantization.
    pub quant: Option<FakeQuant>,
    /// What its checkpoint records (steps, seconds, loss history).
    pub progress: Progress,
}

impl Trained {
    /// Training samples seen.
    pub fn samples(&self) -> u64 {
        self.progress.step * self.config.batch as u64
    }
}

/// The data every model of a study shares, and where its models live.
#[derive(Clone)]
pub struct Study {
    out: PathBuf,
    base: TrainConfig,
    train: Arc<TrainSet>,
    heldout: Arc<[Frame]>,
    /// The held-out labelled images, whole, as 256² frames: what every table scores.
    pub eval: Vec<Frame>,
    /// The held-out images themselves, for frames of other sizes.
    held_real: Vec<RealImage>,
    data_key: String,
    /// The training data with the pseudo-labelled photos in it, and its key, when
    /// `--pseudo` is given: only the climb's photos step trains on it.
    photos: Option<(Arc<TrainSet>, String)>,
    stop: Arc<AtomicBool>,
}

/// Share of real samples in every model's mix (when there are real images to draw).
const REAL_FRACTION: f64 = 0.7;

/// FNV-1a, 64 bits: a hash that stays the same across builds, for directory names.
fn fnv1a(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325, |h, &b| (h ^ b as u64).wrapping_mul(0x0100_0000_01b3))
}

impl Study {
    fn new(a: &Args) -> Result<Study> {
        if a.samples == 0 || a.epoch_samples == 0 || a.batch == 0 {
            bail!("--samples, --epoch-samples and --batch must be positive");
        }
        if a.widths.iter().any(|&w| w == 0 || w > 16) {
            bail!("--widths must lie in 1..=16");
        }
        if a.sides.iter().any(|&s| !(64..=1024).contains(&s) || !s.is_multiple_of(4)) {
            bail!("--sides must be multiples of 4 from 64 to 1024");
        }
        if !(a.pseudo_fraction > 0.0 && a.pseudo_fraction <= 1.0) {
            bail!("--pseudo-fraction must lie in (0, 1]");
        }
        let (mut samples, mut skipped) = a.data.samples()?;
        let (pseudo, pseudo_skipped) = a.data.pseudo_samples()?;
        skipped.extend(pseudo_skipped);
        let held = split_heldout(&mut samples, a.heldout);
        if held.is_empty() {
            bail!("no labelled images to hold out for scoring: give --york, --lcnn/--images or --folder");
        }
        let real = load_real(&samples, &mut skipped);
        let held_real = load_real(&held, &mut skipped);
        let pseudo = load_real(&pseudo, &mut skipped);
        report_skipped(&skipped);
        if let Some(dir) = a.data.pseudo_dir()
            && pseudo.is_empty()
        {
            bail!("{}: no pseudo-labelled photo could be loaded", dir.display());
        }
        let epoch_samples = a.epoch_samples.min(a.samples);
        let base = TrainConfig {
            net: NetConfig::paper(1, ReprName::V6),
            batch: a.batch.min(epoch_samples),
            epochs: a.samples.div_ceil(epoch_samples),
            epoch_samples,
            seed: a.seed,
            real_fraction: if real.is_empty() { 0.0 } else { REAL_FRACTION },
            synth_count: a.synth,
            qat_epochs: 0,
            ..TrainConfig::default()
        };
        eprintln!(
            "study {}: {} labelled images for training, {} held out for scoring, {} pseudo-labelled, {} synthetic scenes; {} samples per model",
            a.name,
            real.len(),
            held_real.len(),
            pseudo.len(),
            a.synth,
            base.epochs * base.epoch_samples
        );
        let train = TrainSet {
            real,
            pseudo: Vec::new(),
            synth: render_synth(a.seed, a.synth),
            distill: Vec::new(),
            distill_fraction: 0.0,
            real_fraction: base.real_fraction,
            pseudo_fraction: 0.0,
            ignore_doubtful: false,
            side: 256,
        };
        let stop = Arc::new(AtomicBool::new(false));
        let flag = stop.clone();
        ctrlc::set_handler(move || flag.store(true, Ordering::SeqCst))
            .context("cannot install the Ctrl-C handler")?;
        let names = |s: &[milsd_data::labels::Sample]| s.iter().map(|s| s.image.clone()).collect::<Vec<_>>();
        // The key without the photos, so that giving --pseudo retrains none of the models
        // that do not learn from them.
        let key = |data: &DataArgs| serde_json::to_string(&(names(&samples), names(&held), data, a.synth));
        let data_key = key(&a.data.without_pseudo())?;
        let photos = if pseudo.is_empty() {
            None
        } else {
            let set = TrainSet {
                real: train.real.clone(),
                pseudo,
                synth: train.synth.clone(),
                distill: Vec::new(),
                real_fraction: REAL_FRACTION,
                pseudo_fraction: a.pseudo_fraction,
                ..train
            };
            Some((Arc::new(set), key(&a.data)?))
        };
        Ok(Study {
            out: a.out.clone(),
            heldout: heldout_frames(&held_real, a.seed ^ 0x5EED, a.synth.min(32), 256).into(),
            eval: held_real.iter().map(real_frame).collect(),
            held_real,
            train: Arc::new(train),
            base,
            data_key,
            photos,
            stop,
        })
    }

    /// The study's recipe for a float model of `net`, before any change.
    pub fn recipe(&self, net: NetConfig) -> TrainConfig {
        TrainConfig { net, ..self.base.clone() }
    }

    /// The directory of model `name` trained by `config` on this study's data.
    fn dir_for(&self, name: &str, config: &TrainConfig) -> Result<PathBuf> {
        self.dir_on(&self.data_key, name, config)
    }

    /// The directory of model `name` trained by `config` on the data of `data_key`.
    fn dir_on(&self, data_key: &str, name: &str, config: &TrainConfig) -> Result<PathBuf> {
        let key = serde_json::to_string(&(config, data_key))?;
        Ok(self.out.join("models").join(format!("{name}-{:016x}", fnv1a(key.as_bytes()))))
    }

    fn run_for(&self, dir: PathBuf, config: TrainConfig) -> Run {
        Run { dir, config, train: self.train.clone(), heldout: self.heldout.clone() }
    }

    /// The study's data at `side`² instead of 256²: the same images, synthetic scenes of
    /// the same seed rendered at that size, held-out frames made at it.
    pub fn resized(&self, side: usize) -> Study {
        let t = &self.train;
        let train = TrainSet {
            real: t.real.clone(),
            pseudo: t.pseudo.clone(),
            synth: render_synth_sized(self.base.seed, t.synth.len(), side),
            distill: Vec::new(),
            side,
            ..*t.as_ref()
        };
        let synth = self.heldout.len() - self.held_real.len();
        Study {
            train: Arc::new(train),
            heldout: heldout_frames(&self.held_real, self.base.seed ^ 0x5EED, synth, side).into(),
            photos: None,
            ..self.clone()
        }
    }

    /// The study on the training data with the pseudo-labelled photos in it (`None`
    /// without `--pseudo`): its models are scored, and their verifiers trained, as the
    /// study's.
    pub fn with_photos(&self) -> Option<Study> {
        let (train, data_key) = self.photos.clone()?;
        Some(Study { train, data_key, photos: None, ..self.clone() })
    }

    /// The study's recipe with the shipped schedule (the last tenth, at least one epoch,
    /// with int8 QAT) on `scale` times the study's samples.
    pub fn shipped_recipe(&self, net: NetConfig, scale: usize) -> TrainConfig {
        let mut c = self.recipe(net);
        c.epochs *= scale;
        c.qat_epochs = (c.epochs / 10).max(1);
        c
    }

    /// The progress of `run` when its schedule is complete (`None` otherwise); reads only
    /// its checkpoint's state, not its weights.
    fn complete(run: &Run) -> Option<Progress> {
        let total = run.steps_per_epoch() * run.config.epochs as u64;
        run.progress().filter(|p| p.step >= total)
    }

    /// The model of `run` when its schedule is complete (`None` otherwise).
    fn finished_run(run: Run) -> Result<Option<Trained>> {
        let Some(progress) = Self::complete(&run) else { return Ok(None) };
        let (model, quant) = load_checkpoint(&run.dir, &run.config)?;
        Ok(Some(Trained { dir: run.dir, config: run.config, model, quant, progress }))
    }

    /// The model directories under `OUT/models`, in name order, each with its name and
    /// recipe hash (`NAME-HASH`).
    fn model_dirs(&self) -> Vec<(PathBuf, String, String)> {
        let mut dirs: Vec<(PathBuf, String, String)> = match std::fs::read_dir(self.out.join("models")) {
            Ok(entries) => entries
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter_map(|dir| {
                    let (name, hash) = dir.file_name()?.to_str()?.rsplit_once('-')?;
                    let (name, hash) = (name.to_string(), hash.to_string());
                    Some((dir, name, hash))
                })
                .collect(),
            Err(_) => Vec::new(),
        };
        dirs.sort();
        dirs
    }

    /// A finished model of the same recipe and data under another name (its directory
    /// ends in the same hash): the climb's QAT step, capacity's W=1 and resolution's 256²
    /// are one model.
    fn same_recipe(&self, dir: &Path, config: &TrainConfig) -> Option<PathBuf> {
        let hash = dir.file_name()?.to_str()?.rsplit_once('-')?.1;
        self.model_dirs()
            .into_iter()
            .map(|(twin, _, h)| (twin, h))
            .find(|(twin, h)| {
                twin != dir
                    && h == hash
                    && Self::complete(&self.run_for(twin.clone(), config.clone())).is_some()
            })
            .map(|(twin, _)| twin)
    }

    /// The model of `config`, named `name`: trained, resumed or reused (same recipe hash,
    /// under this name or, when this name has not started, under another).
    pub fn model(&self, name: &str, config: TrainConfig) -> Result<Trained> {
        let mut dir = self.dir_for(name, &config)?;
        if !dir.exists()
            && let Some(twin) = self.same_recipe(&dir, &config)
        {
            dir = twin;
        }
        let run = self.run_for(dir.clone(), config);
        if Self::complete(&run).is_none() {
            eprintln!("training {name} in {}", dir.display());
        }
        let device = milsd_train::cpu_device();
        let (_, _, complete) = run.train(&device, true, None, self.stop.clone(), true)?;
        if !complete {
            bail!("interrupted while training {name}; run the same command again to continue");
        }
        Self::finished_run(run)?.context("the finished run has no checkpoint")
    }

    /// Every finished model under `OUT/models` that this study's data trained (its
    /// directory's hash matches; with the photos too when `--pseudo` is given) and that
    /// the int8 engine runs (int8 per-channel), with its name, in name order; a recipe
    /// trained under two names counts once. (Builds before the photos step trained every
    /// model on the photos when `--pseudo` was given, under the photos' data key: such
    /// models of an older study directory count too.)
    pub fn finished(&self) -> Result<Vec<(String, Trained)>> {
        let mut out = Vec::new();
        let mut hashes = std::collections::HashSet::new();
        let keys: Vec<&str> = std::iter::once(self.data_key.as_str())
            .chain(self.photos.as_ref().map(|p| p.1.as_str()))
            .collect();
        for (dir, name, hash) in self.model_dirs() {
            let Ok(config) = super::run_config(&dir) else { continue };
            let dirs = keys.iter().map(|key| self.dir_on(key, &name, &config)).collect::<Result<Vec<_>>>()?;
            let ours = dirs.contains(&dir);
            if config.scheme != QuantScheme::DEPLOYED || !ours || hashes.contains(&hash) {
                continue;
            }
            if let Some(t) = Self::finished_run(self.run_for(dir, config))? {
                hashes.insert(hash);
                out.push((name, t));
            }
        }
        Ok(out)
    }

    /// PTQ calibration ranges of a float model, on 32 training samples of the study's seed
    /// made at the model's input size.
    pub fn calibrate(&self, t: &Trained) -> Result<FakeQuant> {
        if t.config.net.input != self.train.side {
            return self.resized(t.config.net.input).calibrate(t);
        }
        let frames: Vec<Vec<u8>> =
            self.train.batch(self.base.seed ^ 0xCA11B, 0, 32).into_iter().map(|f| f.pixels).collect();
        Ok(milsd_train::export::calibrate_model(&t.model, &t.config.net, &frames)?)
    }

    /// The int8 file of a trained model: with its QAT ranges, else by PTQ
    /// ([`Study::calibrate`]); named for its run directory.
    pub fn int8(&self, t: &Trained) -> Result<Vec<u8>> {
        let fq = match &t.quant {
            Some(fq) => fq.clone(),
            None => self.calibrate(t)?,
        };
        let name = t.dir.file_name().map_or(String::new(), |n| n.to_string_lossy().into_owned());
        Ok(milsd_train::export::export_model(&t.model, &t.config.net, &fq, &name)?)
    }

    /// sAP of a model's int8 per-channel export (activation ranges `fq`) run by the int8
    /// engine on the held-out frames.
    pub fn engine_summary(&self, t: &Trained, fq: &FakeQuant) -> Result<Summary> {
        let bytes = milsd_train::export::export_model(&t.model, &t.config.net, fq, "study")?;
        self.engine_summary_of(&bytes, Pipeline::default())
    }

    /// sAP of a `.milsd` model run by the int8 engine on the held-out frames through
    /// pipeline `p`.
    pub fn engine_summary_of(&self, bytes: &[u8], p: Pipeline) -> Result<Summary> {
        Ok(summary(&self.engine_images_of(bytes, p)?))
    }

    /// The held-out frames' ground truth and the detections of a `.milsd` model run by
    /// the int8 engine through pipeline `p`, in the metric's 128² space.
    pub fn engine_images_of(&self, bytes: &[u8], p: Pipeline) -> Result<Vec<ImageEval>> {
        let model = Model::parse(bytes)?;
        let (side, grid) = (model.input_size().0, model.head().out_w);
        let sized: Vec<Frame>;
        let frames = if side == 256 {
            &self.eval
        } else {
            sized = self.held_real.iter().map(|r| real_frame_sized(r, side)).collect();
            &sized
        };
        let base = DecodeOptions { subpixel: !p.centre_cell, ..score_options(model.links_pieces()) };
        let opts = decode_options(&model, base, p.verify, base.threshold, base.top_k)
            .context("the model has no LoI verifier")?;
        let mut det = Detector::new(model, p.tta, opts).keep(base.threshold, base.top_k);
        let mut images = Vec::with_capacity(frames.len());
        for f in frames {
            images.push(image_eval(f, &to_metric_space(&det.run(&f.pixels)?.segments, grid)));
        }
        Ok(images)
    }

    /// A file of the study's output directory.
    pub fn path(&self, file: &str) -> PathBuf {
        self.out.join(file)
    }
}

/// How the engine runs a model for scoring: one view with sub-pixel decoding unless
/// asked otherwise.
#[derive(Debug, Clone, Copy, Default)]
pub struct Pipeline {
    /// Four-view flip TTA.
    pub tta: bool,
    /// Re-score with the model's LoI verifier.
    pub verify: bool,
    /// Decode at the peak cell's centre (no sub-pixel refinement).
    pub centre_cell: bool,
}

/// The frames a study's LoI verifiers train on: the training images whole, with their
/// three flips, and the first 500 of the study's synthetic scenes.
pub fn train_verifier_frames(study: &Study) -> Vec<Frame> {
    let mut frames: Vec<Frame> =
        study.train.real.iter().flat_map(|r| milsd_train::data::flips(&real_frame(r))).collect();
    frames.extend(study.train.synth.iter().take(500).cloned());
    frames
}

/// The decoder settings every study scores with: sAP's candidate count and threshold;
/// `link` for a model trained on pieces.
pub fn score_options(link: bool) -> DecodeOptions {
    DecodeOptions { threshold: 0.01, top_k: 300, link, ..Default::default() }
}

/// The fake-quant scheme of `bits` in the paper's per-tensor or the deployed scheme.
pub fn scheme(bits: u32, per_tensor: bool) -> QuantScheme {
    QuantScheme { bits, deployed: !per_tensor }
}

/// Write `bytes` (text or a model file) to `path`, naming the file on failure.
pub fn write(path: &Path, bytes: impl AsRef<[u8]>) -> Result<()> {
    std::fs::write(path, bytes).with_context(|| format!("{}: cannot write", path.display()))
}

/// Run `milsd study`.
pub fn run(a: Args) -> Result<()> {
    std::fs::create_dir_all(&a.out).with_context(|| format!("{}: cannot create", a.out.display()))?;
    let study = Study::new(&a)?;
    match a.name.as_str() {
        "climb" => climb::run(&study),
        "quant" => quant::run(&study),
        "resolution" => resolution::run(&study, &a.sides),
        "capacity" => capacity::run(&study, &a.widths),
        "frontier" => frontier::run(&study),
        "figures" => figures::run(&study, &a.photos, a.contact),
        other => bail!("unknown study {other:?}"),
    }
}
