//! The training loop: Adam with a cosine schedule from `lr`, random flips, checkpoints
//! every epoch and on Ctrl-C, exact resume, a progress bar, `metrics.csv` and `loss.png`.
//! The last `qat_epochs` epochs fine-tune with fake quantization (BN folded with frozen
//! statistics, activation ranges calibrated once when QAT starts), so the exported int8
//! model is the trained one.

use crate::data::{Frame, TrainSet, tensors};
use crate::distill::Distill;
use crate::export::{calibrate_model, export_model};
use crate::loss::loss;
use crate::model::{MilsdNet, NetConfig};
use crate::quant::{FakeQuant, QuantScheme};
use crate::{TrainError, data};
use burn::module::Module;
use burn::optim::{AdamConfig, GradientsParams};
use burn::tensor::Device;
use indicatif::{ProgressBar, ProgressStyle};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

/// Everything that defines a run; saved as `config.json` in the run directory.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainConfig {
    /// Network.
    pub net: NetConfig,
    /// Batch size.
    pub batch: usize,
    /// Epochs in all (QAT epochs included).
    pub epochs: usize,
    /// Samples per epoch.
    pub epoch_samples: usize,
    /// Peak learning rate (cosine to 0).
    pub lr: f64,
    /// Seed of batches and initialisation.
    pub seed: u64,
    /// Probability that a sample is a real image.
    pub real_fraction: f64,
    /// Probability that a real sample is a pseudo-labelled photo (when there are any).
    #[serde(default)]
    pub pseudo_fraction: f64,
    /// Pseudo-labels as incomplete: no center loss near what LSD finds in a
    /// pseudo-labelled sample and its labels leave out.
    #[serde(default)]
    pub ignore_doubtful: bool,
    /// Synthetic scenes rendered for the run.
    pub synth_count: usize,
    /// Textured synthetic scenes rendered for the run (besides `synth_count` plain ones).
    #[serde(default)]
    pub textured_count: usize,
    /// Photos (files or directories) whose screened patches texture those scenes.
    #[serde(default)]
    pub synth_textures: Vec<PathBuf>,
    /// Final epochs trained with fake quantization (0: float only, export by PTQ).
    pub qat_epochs: usize,
    /// Fake-quant scheme of QAT.
    pub scheme: QuantScheme,
    /// Start from the weights of another run's last checkpoint (same network), e.g.
    /// QAT fine-tuning of a float run: `--init RUN --qat-epochs E --epochs E`.
    #[serde(default)]
    pub init: Option<PathBuf>,
    /// Photos whose targets are a teacher model's maps (absent from the configs of runs
    /// without, so their recipe hashes stay as they were).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub distill: Option<Distill>,
}

impl Default for TrainConfig {
    fn default() -> Self {
        TrainConfig {
            net: NetConfig::paper(1, crate::model::ReprName::V6),
            batch: 16,
            epochs: 300,
            epoch_samples: 1024,
            lr: 1e-3,
            seed: 42,
            real_fraction: 0.5,
            pseudo_fraction: 0.0,
            ignore_doubtful: false,
            synth_count: 2000,
            textured_count: 0,
            synth_textures: Vec::new(),
            qat_epochs: 10,
            scheme: QuantScheme::DEPLOYED,
            init: None,
            distill: None,
        }
    }
}

/// The weights of run `from`'s last checkpoint, which must hold the same network.
fn init_from(from: &Path, net: &NetConfig, model: MilsdNet) -> Result<MilsdNet, TrainError> {
    let cfg_path = from.join("config.json");
    let text = std::fs::read_to_string(&cfg_path).map_err(|e| ck_err(from, e))?;
    let theirs: TrainConfig = serde_json::from_str(&text).map_err(|e| ck_err(&cfg_path, e))?;
    if theirs.net != *net {
        return Err(TrainError::Config(format!(
            "{}: its network (width {}, {:?}, {}) differs from this run's (width {}, {:?}, {})",
            from.display(),
            theirs.net.width,
            theirs.net.repr,
            theirs.net.arch.name(),
            net.width,
            net.repr,
            net.arch.name()
        )));
    }
    let file = from.join("checkpoint").join("model.bpk");
    model.try_load_file(&file).map_err(|e| ck_err(&file, format!("{e:?}")))
}

/// Where the run's state lives, and what was trained on.
pub struct Run {
    /// Run directory.
    pub dir: PathBuf,
    /// Settings.
    pub config: TrainConfig,
    /// Training data (shared by the runs of a study).
    pub train: Arc<TrainSet>,
    /// Held-out frames (never trained on) for the held-out loss.
    pub heldout: Arc<[Frame]>,
}

/// Saved alongside the weights.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
struct State {
    step: u64,
    seconds: f64,
    quant: Option<FakeQuant>,
    history: Vec<(usize, f64, f64)>,
}

/// A run's state as its checkpoint records it.
#[derive(Debug, Clone, PartialEq)]
pub struct Progress {
    /// Optimizer steps done.
    pub step: u64,
    /// Seconds spent training, over all sessions.
    pub seconds: f64,
    /// Per epoch: `(epoch, mean train loss, held-out loss)`.
    pub history: Vec<(usize, f64, f64)>,
}

fn ck_err(path: &Path, what: impl ToString) -> TrainError {
    TrainError::Checkpoint { path: path.display().to_string(), what: what.to_string() }
}

/// Cosine schedule.
pub fn learning_rate(cfg: &TrainConfig, step: u64, total: u64) -> f64 {
    let t = (step as f64 / total.max(1) as f64).min(1.0);
    0.5 * cfg.lr * (1.0 + (std::f64::consts::PI * t).cos())
}

impl Run {
    /// Steps per epoch.
    pub fn steps_per_epoch(&self) -> u64 {
        (self.config.epoch_samples / self.config.batch).max(1) as u64
    }

    fn ckpt(&self) -> PathBuf {
        self.dir.join("checkpoint")
    }

    fn save(&self, model: &MilsdNet, optim_bytes: Vec<u8>, state: &State) -> Result<(), TrainError> {
        let dir = self.ckpt();
        std::fs::create_dir_all(&dir).map_err(|e| ck_err(&dir, e))?;
        // BN running statistics are updated lazily; sync them so the checkpoint holds
        // the values the next step will use (without this a mid-epoch resume drifts).
        for l in &model.layers {
            let _ = l.bn.running_mean.value_sync();
            let _ = l.bn.running_var.value_sync();
        }
        // Write to temporaries, then rename, so an interrupted save never leaves a
        // half-written checkpoint behind.
        let tmp = dir.join("model.bpk.tmp");
        model.clone().save_file(&tmp).map_err(|e| ck_err(&tmp, format!("{e:?}")))?;
        std::fs::write(dir.join("optim.bin.tmp"), optim_bytes).map_err(|e| ck_err(&dir, e))?;
        let json = serde_json::to_vec_pretty(state).map_err(|e| ck_err(&dir, e))?;
        std::fs::write(dir.join("state.json.tmp"), json).map_err(|e| ck_err(&dir, e))?;
        for f in ["model.bpk", "optim.bin", "state.json"] {
            std::fs::rename(dir.join(format!("{f}.tmp")), dir.join(f)).map_err(|e| ck_err(&dir, e))?;
        }
        Ok(())
    }

    /// What the checkpoint records of the run so far (`None` without a checkpoint).
    pub fn progress(&self) -> Option<Progress> {
        let text = std::fs::read_to_string(self.ckpt().join("state.json")).ok()?;
        let s: State = serde_json::from_str(&text).ok()?;
        Some(Progress { step: s.step, seconds: s.seconds, history: s.history })
    }

    /// Whether the directory holds a checkpoint to resume.
    pub fn has_checkpoint(&self) -> bool {
        self.ckpt().join("state.json").is_file()
    }

    /// Train (or resume) until `max_steps` (or the end of the schedule) or Ctrl-C.
    /// Returns the trained model, its fake-quant ranges (if QAT ran) and whether the
    /// schedule is complete.
    pub fn train(
        &self,
        device: &Device,
        resume: bool,
        max_steps: Option<u64>,
        stop: Arc<AtomicBool>,
        progress: bool,
    ) -> Result<(MilsdNet, Option<FakeQuant>, bool), TrainError> {
        let cfg = &self.config;
        let spe = self.steps_per_epoch();
        let total = spe * cfg.epochs as u64;
        let qat_start = spe * cfg.epochs.saturating_sub(cfg.qat_epochs) as u64;
        // Seeded initialisation: a run is a function of its config.
        device.seed(cfg.seed);
        let mut model = cfg.net.init(device);
        let mut optim = AdamConfig::new().init();
        let mut state = State::default();
        if resume && self.has_checkpoint() {
            let dir = self.ckpt();
            model = model.try_load_file(dir.join("model.bpk")).map_err(|e| ck_err(&dir, format!("{e:?}")))?;
            let bytes = std::fs::read(dir.join("optim.bin")).map_err(|e| ck_err(&dir, e))?;
            optim = optim
                .from_bytes(burn::tensor::Bytes::from_bytes_vec(bytes))
                .map_err(|e| ck_err(&dir, format!("{e:?}")))?;
            let text = std::fs::read_to_string(dir.join("state.json")).map_err(|e| ck_err(&dir, e))?;
            state = serde_json::from_str(&text).map_err(|e| ck_err(&dir, e))?;
        } else {
            if let Some(from) = &cfg.init {
                model = init_from(from, &cfg.net, model)?;
            }
            std::fs::create_dir_all(&self.dir).map_err(|e| ck_err(&self.dir, e))?;
            let json = serde_json::to_vec_pretty(cfg).map_err(|e| ck_err(&self.dir, e))?;
            std::fs::write(self.dir.join("config.json"), json).map_err(|e| ck_err(&self.dir, e))?;
        }
        let end = max_steps.map_or(total, |m| (state.step + m).min(total));
        let bar = if progress { ProgressBar::new(end) } else { ProgressBar::hidden() };
        bar.set_style(
            ProgressStyle::with_template(
                "{bar:30} {pos}/{len} steps  {msg}  [{elapsed_precise} < {eta_precise}]",
            )
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
        );
        bar.set_position(state.step);
        let started = Instant::now();
        let seconds_before = state.seconds;
        let (mut epoch_loss, mut epoch_n) = (0.0f64, 0usize);
        while state.step < end {
            if state.step >= qat_start && cfg.qat_epochs > 0 && state.quant.is_none() {
                let frames: Vec<Vec<u8>> =
                    self.train.batch(cfg.seed ^ 0xCA11B, 0, 32).into_iter().map(|f| f.pixels).collect();
                state.quant = Some(calibrate_model(&model.valid(), &cfg.net, &frames)?);
            }
            let t0 = Instant::now();
            let frames = self.train.batch(cfg.seed, state.step, cfg.batch);
            let (x, t) = tensors(&frames, &cfg.net, device);
            let pred = match &state.quant {
                Some(fq) => model.forward_quant(x, cfg.scheme, fq),
                None => model.forward(x),
            };
            let parts = loss(pred, t);
            let value = parts.total.clone().into_scalar::<f32>() as f64;
            if !value.is_finite() {
                return Err(TrainError::Config(format!("loss became {value} at step {}", state.step)));
            }
            let grads = GradientsParams::from_grads(parts.total.backward(), &model);
            model = optim.step(learning_rate(cfg, state.step, total), model, grads);
            state.step += 1;
            epoch_loss += value;
            epoch_n += 1;
            let ips = cfg.batch as f64 / t0.elapsed().as_secs_f64();
            bar.set_position(state.step);
            bar.set_message(format!(
                "loss {value:.4} (center {:.4}, geometry {:.4})  {ips:.1} img/s",
                parts.center, parts.geometry
            ));
            let epoch_done = state.step % spe == 0;
            let interrupted = stop.load(Ordering::SeqCst);
            if epoch_done || interrupted || state.step == end {
                state.seconds = seconds_before + started.elapsed().as_secs_f64();
                if epoch_done {
                    let epoch = (state.step / spe) as usize;
                    let held = self.heldout_loss(&model, device, state.quant.as_ref());
                    state.history.push((epoch, epoch_loss / epoch_n.max(1) as f64, held));
                    (epoch_loss, epoch_n) = (0.0, 0);
                    self.write_metrics(&state.history)?;
                }
                let ob = optim.into_bytes().map_err(|e| ck_err(&self.ckpt(), format!("{e:?}")))?;
                self.save(&model, ob.to_vec(), &state)?;
                if interrupted {
                    bar.abandon_with_message(format!("interrupted at step {}; checkpoint saved", state.step));
                    return Ok((model, state.quant, false));
                }
            }
        }
        bar.finish();
        Ok((model, state.quant, state.step >= total))
    }

    /// Mean loss over the held-out frames (inference mode, never trained on).
    pub fn heldout_loss(&self, model: &MilsdNet, device: &Device, quant: Option<&FakeQuant>) -> f64 {
        let valid = model.valid();
        let dev = device.clone().inner();
        let (mut sum, mut n) = (0.0, 0);
        for chunk in self.heldout.chunks(8) {
            let (x, t) = tensors(chunk, &self.config.net, &dev);
            let pred = match quant {
                Some(fq) => valid.forward_quant(x, self.config.scheme, fq),
                None => valid.forward(x),
            };
            sum += loss(pred, t).total.into_scalar::<f32>() as f64 * chunk.len() as f64;
            n += chunk.len();
        }
        if n == 0 { f64::NAN } else { sum / n as f64 }
    }

    fn write_metrics(&self, history: &[(usize, f64, f64)]) -> Result<(), TrainError> {
        let mut csv = String::from("epoch,train_loss,heldout_loss\n");
        for (e, t, h) in history {
            csv.push_str(&format!("{e},{t:.6},{h:.6}\n"));
        }
        let p = self.dir.join("metrics.csv");
        std::fs::write(&p, csv).map_err(|e| ck_err(&p, e))?;
        crate::plot::loss_plot(&self.dir.join("loss.png"), history).map_err(|e| ck_err(&self.dir, e))
    }

    /// Export the trained model: QAT ranges when QAT ran, else PTQ calibration.
    pub fn export(
        &self,
        model: &MilsdNet,
        quant: Option<&FakeQuant>,
        name: &str,
    ) -> Result<Vec<u8>, TrainError> {
        let fq = match quant {
            Some(fq) => fq.clone(),
            None => {
                let frames: Vec<Vec<u8>> = self
                    .train
                    .batch(self.config.seed ^ 0xCA11B, 0, 32)
                    .into_iter()
                    .map(|f| f.pixels)
                    .collect();
                calibrate_model(&model.valid(), &self.config.net, &frames)?
            }
        };
        export_model(&model.valid(), &self.config.net, &fq, name)
    }
}

/// Held-out frames of `side`²: full real images and synthetic scenes of a separate seed.
pub fn heldout_frames(real: &[data::RealImage], synth_seed: u64, synth: usize, side: usize) -> Vec<Frame> {
    let mut v: Vec<Frame> = real.iter().map(|r| data::real_frame_sized(r, side)).collect();
    v.extend(data::render_synth_sized(synth_seed, synth, side));
    v
}

/// The model of a run's last checkpoint (inference mode) and its QAT ranges, if any.
pub fn load_checkpoint(
    dir: &Path,
    config: &TrainConfig,
) -> Result<(MilsdNet, Option<FakeQuant>), TrainError> {
    let ck = dir.join("checkpoint");
    let device = burn::tensor::Device::flex();
    let model = config
        .net
        .init(&device)
        .try_load_file(ck.join("model.bpk"))
        .map_err(|e| ck_err(&ck, format!("{e:?}")))?;
    let text = std::fs::read_to_string(ck.join("state.json")).map_err(|e| ck_err(&ck, e))?;
    let state: State = serde_json::from_str(&text).map_err(|e| ck_err(&ck, e))?;
    Ok((model, state.quant))
}

/// Export the last checkpoint of a run directory: with its QAT ranges when QAT has
/// started, else by PTQ calibrated on 32 synthetic scenes of the run's seed.
pub fn export_checkpoint(dir: &Path, config: &TrainConfig) -> Result<Vec<u8>, TrainError> {
    let (model, quant) = load_checkpoint(dir, config)?;
    let fq = match quant {
        Some(fq) => fq,
        None => {
            let frames: Vec<Vec<u8>> = data::render_synth_sized(config.seed ^ 0xCA11B, 32, config.net.input)
                .into_iter()
                .map(|f| f.pixels)
                .collect();
            calibrate_model(&model, &config.net, &frames)?
        }
    };
    export_model(&model, &config.net, &fq, &config.net.model_name())
}
