//! `milsd train`.

use anyhow::{Context, Result, bail};
use milsd_data::labels::{Sample, Skipped, load_folder, load_lcnn, load_lcnn_scored, load_york};
use milsd_data::synth::textures::PATCHES_PER_PHOTO;
use milsd_export::network::Arch;
use milsd_train::data::{Frame, TrainSet, load_real, render_synth_sized, render_textured};
use milsd_train::distill::{Distill, cache, teacher_crc, teacher_frames};
use milsd_train::model::{NetConfig, ReprName};
use milsd_train::quant::QuantScheme;
use milsd_train::training::{Run, TrainConfig, heldout_frames};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

/// Train MiLSD on real labelled images and synthetic scenes; resumable.
///
/// Examples:
///   milsd train --york ../shared/data/york-urban --out runs/w1
///   milsd train --lcnn wireframe/train.json --images wireframe/images --out runs/wf
///   milsd train --folder my_images/ --width 4 --out runs/mine
///   milsd train --out runs/w1 --resume
///   milsd train --york ../shared/data/york-urban --distill photos/ --teacher models/milsd-w4-v6.milsd \
///       --teacher-tta --out runs/distilled      a W=1 student of the W=4 model on photos
///   milsd train --york ../shared/data/york-urban --init runs/float --epochs 8 --qat-epochs 8 \
///       --lr 1e-4 --out runs/qat                  QAT fine-tuning of a float run
#[derive(clap::Args)]
#[command(verbatim_doc_comment)]
pub struct Args {
    /// Run directory (config, checkpoints, metrics.csv, loss.png, model.milsd).
    #[arg(long)]
    out: PathBuf,
    /// Continue the run in --out from its last checkpoint, on its recorded settings and
    /// images (config.json, data.json).
    #[arg(long)]
    resume: bool,
    /// Start from another run's last checkpoint (same --width and --repr): QAT
    /// fine-tuning of a float run with --qat-epochs equal to --epochs and a small --lr.
    #[arg(long)]
    init: Option<PathBuf>,
    #[command(flatten)]
    data: DataArgs,
    #[command(flatten)]
    distill: DistillArgs,
    /// Real images held out (not trained on) for the held-out loss, taken from the end.
    #[arg(long, default_value_t = 6)]
    heldout: usize,
    /// Synthetic scenes rendered for training (0: none).
    #[arg(long, default_value_t = 2000)]
    synth: usize,
    /// Textured synthetic scenes (`milsd synth --textures`) rendered besides --synth.
    #[arg(long, default_value_t = 0, requires = "synth_textures")]
    textured: usize,
    /// Photos (files or directories) whose patches texture the --textured scenes.
    #[arg(long, num_args = 1..)]
    synth_textures: Vec<PathBuf>,
    /// Probability that a training sample is a real image.
    #[arg(long, default_value_t = 0.7)]
    real_fraction: f64,
    /// Probability that a real sample is one of the --pseudo photos rather than a
    /// human-labelled image.
    #[arg(long, default_value_t = 0.5)]
    pseudo_fraction: f64,
    /// Treat the --pseudo labels as incomplete: no center loss within a cell of what
    /// LSD finds in a pseudo-labelled sample (one view) but its labels leave out, so the
    /// network is not taught silence on lines the teacher was unsure of.
    #[arg(long, requires = "pseudo")]
    ignore_doubtful: bool,
    /// Width multiplier W (1: ~25k parameters, 4: ~0.39M).
    #[arg(long, default_value_t = 1)]
    width: usize,
    /// Output representation: v6 (F-Clip), v2 (center + displacement), v1 (heatmap).
    #[arg(long, default_value = "v6")]
    repr: String,
    /// Backbone: paper (the paper's network), d321 or d521 (its three stride-1 3x3
    /// layers dilated 3, 2, 1 or 5, 2, 1: receptive field 59 or 75 px instead of 35), ctx
    /// (the paper's plus a context path at 1/16 of the input: 131 px).
    #[arg(long, default_value = "paper", value_parser = Arch::ALL.map(Arch::name))]
    arch: String,
    /// Side of the square input frame, a multiple of 4 from 64 to 1024 (the paper: 256;
    /// the output grid is half of it).
    #[arg(long, default_value_t = 256)]
    input: usize,
    /// Train on pieces: GT lines longer than 16 cells become overlapping 16-cell pieces
    /// (each piece's midpoint then sees both its ends); the exported model is flagged so
    /// that decoding links its pieces back into whole lines.
    #[arg(long)]
    pieces: bool,
    /// Batch size.
    #[arg(long, default_value_t = 16)]
    batch: usize,
    /// Epochs in all, QAT epochs included (the paper: 300).
    #[arg(long, default_value_t = 300)]
    epochs: usize,
    /// Samples per epoch.
    #[arg(long, default_value_t = 1024)]
    epoch_samples: usize,
    /// Final epochs trained with fake quantization (0: float only; export then uses PTQ).
    #[arg(long, default_value_t = 10)]
    qat_epochs: usize,
    /// Fake-quant bits for QAT (8 or 4; 4 bits cannot be exported).
    #[arg(long, default_value_t = 8)]
    bits: u32,
    /// Use the paper's study setting (per-tensor symmetric) instead of the deployed scheme.
    #[arg(long)]
    per_tensor: bool,
    /// Peak learning rate (Adam, cosine schedule).
    #[arg(long, default_value_t = 1e-3)]
    lr: f64,
    /// Seed of initialisation and batches.
    #[arg(long, default_value_t = 42)]
    seed: u64,
    /// Training device: cpu (burn's flex backend), or wgpu / cuda in a build with
    /// `--features wgpu` / `cuda`.
    #[arg(long, default_value = "cpu")]
    device: String,
    /// Stop after this many steps (the run can be resumed).
    #[arg(long)]
    max_steps: Option<u64>,
}

/// Distillation: photos whose targets are a teacher model's maps.
#[derive(clap::Args)]
pub struct DistillArgs {
    /// Photos (files or directories) without labels whose targets are the --teacher's
    /// head maps (the student learns what the teacher sees in them).
    #[arg(long, num_args = 1.., requires = "teacher")]
    distill: Vec<PathBuf>,
    /// The distillation teacher: an int8 .milsd model with the student's --repr, --input
    /// and --pieces (typically a wider one).
    #[arg(long, requires = "distill")]
    teacher: Option<PathBuf>,
    /// The teacher runs with four-view flip TTA.
    #[arg(long, requires = "distill")]
    teacher_tta: bool,
    /// --distill photos whose name (path below the input, `/` as `__`, as in `milsd
    /// pseudo-label`) contains this text are left out (held-out scenes; repeatable).
    #[arg(long, requires = "distill")]
    distill_heldout: Vec<String>,
    /// Probability that a training sample is one of the --distill photos.
    #[arg(long, default_value_t = 0.3, requires = "distill")]
    distill_fraction: f64,
}

impl DistillArgs {
    /// The distillation of a new run, if asked for.
    fn config(&self) -> Result<Option<Distill>> {
        let Some(teacher) = &self.teacher else { return Ok(None) };
        if !(self.distill_fraction > 0.0 && self.distill_fraction <= 1.0) {
            bail!("--distill-fraction must be in (0, 1]");
        }
        Ok(Some(Distill {
            teacher: teacher.clone(),
            teacher_crc: teacher_crc(&read_teacher(teacher)?),
            tta: self.teacher_tta,
            photos: self.distill.clone(),
            heldout: self.distill_heldout.clone(),
            fraction: self.distill_fraction,
        }))
    }
}

fn read_teacher(path: &Path) -> Result<Vec<u8>> {
    std::fs::read(path).with_context(|| format!("{}: cannot read the teacher", path.display()))
}

/// The teacher of `d`, refused if it changed since the run started: read before
/// anything else loads (`teacher_frames` refuses a teacher unlike the student before
/// its first photo).
fn checked_teacher(d: &Distill) -> Result<Vec<u8>> {
    let teacher = read_teacher(&d.teacher)?;
    if teacher_crc(&teacher) != d.teacher_crc {
        bail!("{}: the teacher changed since the run started; start a new run", d.teacher.display());
    }
    Ok(teacher)
}

/// The photos of `d` and `teacher`'s maps of them (the held-out scenes left out), kept
/// in the run directory `out` for a resume.
fn distill_frames(
    d: &Distill,
    teacher: &[u8],
    net: &NetConfig,
    out: &Path,
    skipped: &mut Vec<Skipped>,
) -> Result<Vec<Frame>> {
    let all = super::named_photos(&d.photos)?;
    let given = all.len();
    let photos: Vec<PathBuf> = all
        .into_iter()
        .filter(|p| !d.heldout.iter().any(|k| p.name.contains(k.as_str())))
        .map(|p| p.path)
        .collect();
    let held = given - photos.len();
    let start = std::time::Instant::now();
    let cache = out.join(cache::FILE);
    let (frames, read) = teacher_frames(teacher, net, d.tta, &photos, Some(&cache), skipped)
        .with_context(|| d.teacher.display().to_string())?;
    if frames.is_empty() {
        bail!("--distill: no photo could be loaded ({given} photos, {held} of them held out)");
    }
    let how = if read { format!("read from {}", cache.display()) } else { "computed".into() };
    eprintln!(
        "the teacher's maps of {} photos ({held} held out) {how} in {:.1} s",
        frames.len(),
        start.elapsed().as_secs_f64()
    );
    Ok(frames)
}

/// The labelled training images, from any of the supported layouts. A run keeps them
/// in `data.json`, so that `--resume` trains on the same images.
#[derive(clap::Args, Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct DataArgs {
    /// York Urban root (images/, line-segment.json, manhattan.json, split.json); its train split is used.
    #[arg(long)]
    york: Option<PathBuf>,
    /// York Urban labels to train on: line-segment (dense) or manhattan.
    #[arg(long, default_value = "line-segment")]
    york_gt: String,
    /// An L-CNN label file (e.g. Wireframe train.json) ...
    #[arg(long, requires = "images")]
    lcnn: Option<PathBuf>,
    /// ... and the directory of its images.
    #[arg(long)]
    images: Option<PathBuf>,
    /// A folder of images each with a same-named .json holding {"lines": [...]}.
    #[arg(long)]
    folder: Option<PathBuf>,
    /// A dataset of `milsd pseudo-label` (DIR/train.json, DIR/images): photos with
    /// pseudo-labels, drawn apart from the labelled images (--pseudo-fraction).
    #[arg(long)]
    #[serde(default)]
    pseudo: Option<PathBuf>,
    /// Keep only the --pseudo lines scored (the teachers' agreement) at least this.
    #[arg(long, requires = "pseudo")]
    #[serde(default)]
    pseudo_min_score: Option<f64>,
}

impl DataArgs {
    /// The `--pseudo` dataset given, if any.
    pub fn pseudo_dir(&self) -> Option<&Path> {
        self.pseudo.as_deref()
    }

    /// The same sources without the pseudo-labelled photos.
    pub fn without_pseudo(&self) -> DataArgs {
        DataArgs { pseudo: None, pseudo_min_score: None, ..self.clone() }
    }

    /// Whether no image source is given.
    fn is_empty(&self) -> bool {
        self.york.is_none() && self.lcnn.is_none() && self.folder.is_none() && self.pseudo.is_none()
    }

    /// The pseudo-labelled photos given, and those left out (with the reason).
    pub fn pseudo_samples(&self) -> Result<(Vec<Sample>, Vec<Skipped>)> {
        match &self.pseudo {
            Some(d) => {
                Ok(load_lcnn_scored(&d.join("train.json"), &d.join("images"), None, self.pseudo_min_score)?)
            }
            None => Ok((Vec::new(), Vec::new())),
        }
    }

    /// Every labelled sample given, and those left out (with the reason).
    pub fn samples(&self) -> Result<(Vec<Sample>, Vec<Skipped>)> {
        let mut samples: Vec<Sample> = Vec::new();
        let mut skipped = Vec::new();
        if let Some(y) = &self.york {
            let (s, k) = load_york(y, &self.york_gt, "train")?;
            samples.extend(s);
            skipped.extend(k);
        }
        if let (Some(l), Some(i)) = (&self.lcnn, &self.images) {
            let (s, k) = load_lcnn(l, i, None)?;
            samples.extend(s);
            skipped.extend(k);
        }
        if let Some(f) = &self.folder {
            let (s, k) = load_folder(f)?;
            samples.extend(s);
            skipped.extend(k);
        }
        Ok((samples, skipped))
    }
}

/// The last `n` labelled samples (at most a fifth of them), taken out of `samples`: the
/// images `--heldout` keeps unseen, by `milsd train` and by `milsd train-verifier` alike.
pub fn split_heldout(samples: &mut Vec<Sample>, n: usize) -> Vec<Sample> {
    let held = n.min(samples.len() / 5);
    samples.split_off(samples.len() - held)
}

/// Print each skipped sample with its reason, and the count.
pub fn report_skipped(skipped: &[Skipped]) {
    for s in skipped {
        eprintln!("skipped {}: {}", s.path, s.reason);
    }
    if !skipped.is_empty() {
        eprintln!("{} samples skipped", skipped.len());
    }
}

/// The images of this run: those given, recorded in `data.json` for a new run; on
/// `--resume` the recorded ones (given ones must then be the same).
fn run_data(a: &Args) -> Result<DataArgs> {
    let path = a.out.join("data.json");
    if !a.resume {
        std::fs::create_dir_all(&a.out).with_context(|| format!("{}: cannot create", a.out.display()))?;
        let json = serde_json::to_vec_pretty(&a.data)?;
        std::fs::write(&path, json).with_context(|| format!("{}: cannot write", path.display()))?;
        return Ok(a.data.clone());
    }
    let Ok(text) = std::fs::read_to_string(&path) else {
        return Ok(a.data.clone()); // a run from before data.json: what is given now
    };
    let stored: DataArgs =
        serde_json::from_str(&text).with_context(|| format!("{}: invalid run data", path.display()))?;
    if !a.data.is_empty() && a.data != stored {
        bail!(
            "{}: this run trains on other images ({}); resume without data options, or start a new run",
            a.out.display(),
            path.display()
        );
    }
    Ok(stored)
}

/// Run `milsd train`.
pub fn run(a: Args) -> Result<()> {
    let config = if a.resume {
        let p = a.out.join("config.json");
        let text = std::fs::read_to_string(&p).with_context(|| format!("{}: cannot resume", p.display()))?;
        let config: TrainConfig =
            serde_json::from_str(&text).with_context(|| format!("{}: invalid run config", p.display()))?;
        if a.distill.teacher.is_some() && config.distill.is_none() {
            bail!(
                "{}: this run trains without distillation; resume without distillation options",
                a.out.display()
            );
        }
        if a.distill.teacher.is_some() && a.distill.config()? != config.distill {
            bail!(
                "{}: this run distills from other photos or another teacher; resume without distillation options, or start a new run",
                a.out.display()
            );
        }
        config
    } else {
        if a.out.join("checkpoint").exists() {
            bail!(
                "{}: already holds a run; pass --resume to continue it or choose another --out",
                a.out.display()
            );
        }
        let repr =
            ReprName::parse(&a.repr).with_context(|| format!("unknown representation {:?}", a.repr))?;
        if !matches!(a.bits, 4 | 8) {
            bail!("--bits must be 8 or 4");
        }
        if a.batch == 0 || a.epochs == 0 || a.width == 0 || a.width > 16 {
            bail!("--batch, --epochs and --width must be positive (width at most 16)");
        }
        if !(64..=1024).contains(&a.input) || !a.input.is_multiple_of(4) {
            bail!("--input must be a multiple of 4 from 64 to 1024");
        }
        TrainConfig {
            net: NetConfig {
                width: a.width,
                repr,
                arch: Arch::parse(&a.arch).unwrap_or_default(),
                pieces: a.pieces,
                input: a.input,
            },
            batch: a.batch,
            epochs: a.epochs,
            epoch_samples: a.epoch_samples,
            lr: a.lr,
            seed: a.seed,
            real_fraction: a.real_fraction,
            pseudo_fraction: a.pseudo_fraction,
            ignore_doubtful: a.ignore_doubtful,
            synth_count: a.synth,
            textured_count: a.textured,
            synth_textures: a.synth_textures.clone(),
            qat_epochs: a.qat_epochs.min(a.epochs),
            scheme: QuantScheme { bits: a.bits, deployed: !a.per_tensor },
            init: a.init.clone(),
            distill: a.distill.config()?,
        }
    };
    let device = milsd_train::device(&a.device)?;
    let data = run_data(&a)?;
    let teacher = config.distill.as_ref().map(checked_teacher).transpose()?;
    let (mut samples, mut skipped) = data.samples()?;
    let (pseudo_samples, pseudo_skipped) = data.pseudo_samples()?;
    skipped.extend(pseudo_skipped);
    if samples.is_empty() && pseudo_samples.is_empty() && config.synth_count == 0 && config.distill.is_none()
    {
        bail!("no training data: give --york, --lcnn/--images, --folder, --pseudo, --distill or --synth N");
    }
    let held_samples = split_heldout(&mut samples, a.heldout);
    let real = load_real(&samples, &mut skipped);
    let held_real = load_real(&held_samples, &mut skipped);
    let pseudo = load_real(&pseudo_samples, &mut skipped);
    let distill = match (&config.distill, &teacher) {
        (Some(d), Some(t)) => distill_frames(d, t, &config.net, &a.out, &mut skipped)?,
        _ => Vec::new(),
    };
    report_skipped(&skipped);
    eprintln!(
        "training on {} labelled images ({} held out), {} pseudo-labelled photos, {} photos with the teacher's maps and {} synthetic scenes ({} textured)",
        real.len(),
        held_real.len(),
        pseudo.len(),
        distill.len(),
        config.synth_count + config.textured_count,
        config.textured_count
    );
    let side = config.net.input;
    let mut synth = render_synth_sized(config.seed, config.synth_count, side);
    if config.textured_count > 0 && side != 256 {
        bail!("textured synthetic scenes are rendered at 256² only: drop --textured or --input");
    }
    if config.textured_count > 0 {
        let textures = super::synth::load_textures(&config.synth_textures, PATCHES_PER_PHOTO, config.seed)?;
        synth.extend(render_textured(config.seed ^ 0x7E47, config.textured_count, &textures));
    }
    let heldout = heldout_frames(&held_real, config.seed ^ 0x5EED, 32, side);
    let run = Run {
        dir: a.out.clone(),
        train: Arc::new(TrainSet {
            real,
            pseudo,
            synth,
            distill,
            distill_fraction: config.distill.as_ref().map_or(0.0, |d| d.fraction),
            real_fraction: config.real_fraction,
            pseudo_fraction: config.pseudo_fraction,
            ignore_doubtful: config.ignore_doubtful,
            side,
        }),
        heldout: heldout.into(),
        config,
    };
    let stop = Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    ctrlc::set_handler(move || flag.store(true, Ordering::SeqCst))
        .context("cannot install the Ctrl-C handler")?;
    let (model, quant, complete) = run.train(&device, a.resume, a.max_steps, stop, true)?;
    if !complete {
        eprintln!(
            "stopped before the end of the schedule; continue with: milsd train --out {} --resume",
            a.out.display()
        );
        return Ok(());
    }
    let name = run.config.net.model_name();
    if run.config.scheme != QuantScheme::DEPLOYED {
        eprintln!(
            "trained with a study scheme ({}-bit); the engine runs int8 per-channel models only, nothing exported",
            run.config.scheme.bits
        );
        return Ok(());
    }
    let bytes = run.export(&model, quant.as_ref(), &name)?;
    let path = a.out.join("model.milsd");
    std::fs::write(&path, &bytes).with_context(|| format!("{}: cannot write", path.display()))?;
    eprintln!("exported {} ({} bytes)", path.display(), bytes.len());
    Ok(())
}
