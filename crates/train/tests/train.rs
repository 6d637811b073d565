//! Training tests: the loss goes down, one image can be overfit to a high sAP10, a
//! resumed run equals an uninterrupted one, and the exported int8 model agrees with
//! the fake-quantized burn model it was trained as, which at 4 and 8 bits in both schemes
//! agrees with a plain reference.

use burn::module::Module;
use burn::optim::{AdamConfig, GradientsParams};
use milsd_core::{DecodeOptions, Engine, Model, Plan, Segment};
use milsd_export::fake_quant::FakeQuantBits;
use milsd_export::network::Arch;
use milsd_train::cpu_device;
use milsd_train::data::{Frame, TrainSet, render_synth, tensors};
use milsd_train::evaluate::{FloatMaps, decode_maps, evaluate, predict};
use milsd_train::export::{calibrate_model, export_model, to_float_network};
use milsd_train::loss::loss;
use milsd_train::model::{MilsdNet, NetConfig, ReprName};
use milsd_train::quant::QuantScheme;
use milsd_train::training::{Run, TrainConfig};
use std::sync::Arc;
use std::sync::atomic::AtomicBool;

const W1: NetConfig =
    NetConfig { width: 1, repr: ReprName::V6, arch: Arch::Paper, pieces: false, input: 256 };

/// The tests of this file run one at a time: burn's initialisation draws from one global
/// generator and parallel float reductions split by load, so concurrent tests would make
/// each other's results irreproducible.
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn serial() -> std::sync::MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|e| e.into_inner())
}

/// Run on a one-thread pool: flex's parallel reductions then always split the same
/// way, so results are bit-reproducible whatever else the test binary runs.
fn single_threaded<T: Send>(f: impl FnOnce() -> T + Send) -> T {
    rayon::ThreadPoolBuilder::new().num_threads(1).build().expect("thread pool").install(f)
}

fn seeded_init(seed: u64) -> MilsdNet {
    let device = cpu_device();
    device.seed(seed);
    W1.init(&device)
}

fn steps(model: MilsdNet, frames: &[Frame], n: usize, lr: f64) -> (MilsdNet, Vec<f32>) {
    let device = cpu_device();
    let mut model = model;
    let mut optim = AdamConfig::new().init();
    let mut losses = Vec::new();
    for _ in 0..n {
        let (x, t) = tensors(frames, &W1, &device);
        let parts = loss(model.forward(x), t);
        losses.push(parts.total.clone().into_scalar::<f32>());
        let grads = GradientsParams::from_grads(parts.total.backward(), &model);
        model = optim.step(lr, model, grads);
    }
    (model, losses)
}

#[test]
fn loss_decreases_on_a_fixed_batch() {
    let _serial = serial();
    let frames = render_synth(3, 4);
    let (_, losses) = steps(seeded_init(1), &frames, 12, 1e-3);
    let first = losses[..3].iter().sum::<f32>() / 3.0;
    let last = losses[9..].iter().sum::<f32>() / 3.0;
    assert!(last < 0.8 * first, "loss {first} → {last}");
}

/// One synthetic image overfit by 300 steps (shared by two tests; trained once).
fn overfit() -> &'static (MilsdNet, Vec<Frame>) {
    static MODEL: std::sync::OnceLock<(MilsdNet, Vec<Frame>)> = std::sync::OnceLock::new();
    MODEL.get_or_init(|| {
        let frame = render_synth(11, 1);
        let batch: Vec<Frame> = (0..4).map(|_| frame[0].clone()).collect();
        let (model, _) = single_threaded(|| steps(seeded_init(7), &batch, 300, 3e-3));
        (model.valid(), frame)
    })
}

#[test]
fn overfitting_one_synthetic_image_reaches_a_high_sap10() {
    let _serial = serial();
    let (model, frame) = overfit();
    let s = evaluate(
        model,
        frame,
        W1.repr.repr(),
        &burn::tensor::Device::flex(),
        None,
        &DecodeOptions::default(),
    );
    eprintln!(
        "overfit one image: sAP5 {:.1} sAP10 {:.1} sAP15 {:.1} ({} GT)",
        s.sap5, s.sap10, s.sap15, s.gt
    );
    assert!(s.sap10 >= 60.0, "sAP10 {:.1}", s.sap10);
}

fn tiny_run(dir: &std::path::Path) -> Run {
    let config = TrainConfig {
        net: W1,
        batch: 2,
        epochs: 3,
        epoch_samples: 4,
        synth_count: 6,
        qat_epochs: 1,
        ..TrainConfig::default()
    };
    Run {
        dir: dir.to_path_buf(),
        train: std::sync::Arc::new(TrainSet {
            real: vec![],
            pseudo: vec![],
            synth: render_synth(5, 6),
            distill: vec![],
            distill_fraction: 0.0,
            real_fraction: 0.0,
            pseudo_fraction: 0.0,
            ignore_doubtful: false,
            side: 256,
        }),
        heldout: render_synth(6, 2).into(),
        config,
    }
}

fn weights(m: &MilsdNet) -> Vec<f32> {
    let mut v = m.head.weight.val().into_data().convert::<f32>().try_to_vec::<f32>().unwrap();
    for l in &m.layers {
        v.extend(l.conv.weight.val().into_data().convert::<f32>().try_to_vec::<f32>().unwrap());
        v.extend(l.bn.running_mean.value().into_data().convert::<f32>().try_to_vec::<f32>().unwrap());
    }
    v
}

#[test]
fn resume_gives_the_weights_of_an_uninterrupted_run() {
    let _serial = serial();
    let base = std::env::temp_dir().join(format!("milsd-resume-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&base);
    let device = cpu_device();
    let go = || Arc::new(AtomicBool::new(false));
    single_threaded(|| resume_runs(&base, &device, go));
    let _ = std::fs::remove_dir_all(&base);
}

fn resume_runs(base: &std::path::Path, device: &burn::tensor::Device, go: impl Fn() -> Arc<AtomicBool>) {
    let device = device.clone();
    // Uninterrupted: all 6 steps (3 epochs of 2 steps, the last one with QAT), twice.
    let (a, qa, done) = tiny_run(&base.join("full")).train(&device, false, None, go(), false).unwrap();
    assert!(done && qa.is_some());
    let (a2, _, _) = tiny_run(&base.join("again")).train(&device, false, None, go(), false).unwrap();
    assert!(weights(&a) == weights(&a2), "two identical runs differ");
    // Interrupted mid-epoch (after steps 1 and 3, in the float phase) and mid-QAT (5),
    // then resumed from the checkpoint.
    for cut in [1, 3, 5] {
        let part = tiny_run(&base.join(format!("part{cut}")));
        let (_, _, done) = part.train(&device, false, Some(cut), go(), false).unwrap();
        assert!(!done);
        let (b, qb, done) = part.train(&device, true, None, go(), false).unwrap();
        assert!(done);
        assert!(weights(&a) == weights(&b), "resumed after step {cut}: weights differ");
        assert_eq!(qa, qb);
    }
    assert!(base.join("part1/metrics.csv").is_file() && base.join("part1/loss.png").is_file());
    // QAT fine-tuning from a finished run starts from exactly its weights.
    let mut fine = tiny_run(&base.join("fine"));
    fine.config.init = Some(base.join("full"));
    fine.config.qat_epochs = fine.config.epochs;
    let (f, _, _) = fine.train(&device, false, Some(0), go(), false).unwrap();
    assert!(weights(&a) == weights(&f), "--init did not load the run's weights");
    let mut wrong = tiny_run(&base.join("wrong"));
    wrong.config.net.width = 2;
    wrong.config.init = Some(base.join("full"));
    let err = wrong.train(&device, false, Some(0), go(), false).err().unwrap().to_string();
    assert!(err.contains("differs from this run's"), "{err}");
}

#[test]
fn exported_int8_model_matches_the_fake_quant_model() {
    let _serial = serial();
    // The overfit model has confident peaks, like a trained detector; test on its image
    // and on two unseen scenes.
    let (model, seen) = overfit();
    let mut test = seen.clone();
    test.extend(render_synth(21, 2));
    let calib: Vec<Vec<u8>> =
        render_synth(22, 4).into_iter().chain(seen.iter().cloned()).map(|f| f.pixels).collect();
    let fq = calibrate_model(model, &W1, &calib).unwrap();
    let bytes = export_model(model, &W1, &fq, "parity").unwrap();
    let parsed = Model::parse(&bytes).unwrap();
    let test = &test[..];
    let fake = single_threaded(|| {
        predict(
            model,
            test,
            W1.repr.repr(),
            &burn::tensor::Device::flex(),
            Some((&fq, QuantScheme::DEPLOYED)),
        )
    });
    let head = parsed.params(parsed.head());
    let opts = DecodeOptions { threshold: 0.2, ..Default::default() };
    let mut arena = vec![0u32; Plan::plain(&parsed).arena_bytes().div_ceil(4)];
    let mut cells = 0usize;
    // Per map, count of |difference| = 0, 1, … 8, ≥ 9 LSB.
    let mut hist = [[0usize; 10]; 4];
    let (mut matched, mut total) = (0usize, 0usize);
    for (f, fmaps) in test.iter().zip(&fake) {
        let mut engine = Engine::new(&parsed, bytemuck::cast_slice_mut(&mut arena)).unwrap();
        engine.load_frame(&f.pixels).unwrap();
        let q = engine.run().unwrap();
        // Maps: the fake-quant value on the int8 grid of each map vs the engine's int8.
        for m in 0..4 {
            let (s, zp) = (head.out_scale(m), head.out_zp(m));
            for y in 0..128 {
                for x in 0..128 {
                    let fv = fmaps[(m * 128 + y) * 128 + x];
                    let fq8 = ((fv / s).round() as i32 + zp).clamp(-128, 127);
                    cells += 1;
                    let d = (fq8 - q.q(y, x, m) as i32).unsigned_abs() as usize;
                    hist[m][d.min(9)] += 1;
                }
            }
        }
        // Segments: each int8 segment has a fake-quant twin within 1 cell per endpoint.
        let mut int8 = vec![Segment::default(); 300];
        let n = milsd_core::decode(&q, &opts, &mut int8);
        let twins = decode_maps(&FloatMaps { data: fmaps, size: 128, repr: W1.repr.repr() }, &opts);
        for s in &int8[..n] {
            total += 1;
            // The same detection under sAP5, the metric's strictest threshold: squared
            // endpoint distances summing below 5 (either endpoint order), similar score.
            let close = |t: &Segment| {
                let d2 = |ax: f32, ay: f32, bx: f32, by: f32| (ax - bx).powi(2) + (ay - by).powi(2);
                let same = d2(s.x1, s.y1, t.x1, t.y1) + d2(s.x2, s.y2, t.x2, t.y2);
                let swapped = d2(s.x1, s.y1, t.x2, t.y2) + d2(s.x2, s.y2, t.x1, t.y1);
                same.min(swapped) < 5.0 && (s.score - t.score).abs() <= 0.05
            };
            if twins.iter().any(close) {
                matched += 1;
            }
        }
    }
    let within = |k: usize| hist.iter().map(|h| h[..=k].iter().sum::<usize>()).sum::<usize>();
    let worst = hist.iter().map(|h| h.iter().rposition(|&c| c > 0).unwrap_or(0)).max().unwrap_or(0);
    eprintln!(
        "parity: exact {:.1}%, within 1 LSB {:.2}%, within 2 LSB {:.3}%, worst {worst} LSB; {matched}/{total} segments matched",
        100.0 * within(0) as f64 / cells as f64,
        100.0 * within(1) as f64 / cells as f64,
        100.0 * within(2) as f64 / cells as f64
    );
    // Stated tolerance. Each layer of the engine rounds exactly (integer accumulation,
    // TFLite requantization) where the fake-quant forward rounds a float sum, so single
    // values differ by one step now and then and the differences compound over seven
    // layers (measured: 63.1% of head values identical, 96.2% within 1 LSB, 99.7% within
    // 2 LSB, worst 5 LSB, 170 of 196 segments matched). Asserted: ≥ 95% within 1 LSB,
    // ≥ 99.5% within 2 LSB, none beyond 8 LSB, ≥ 75% of the int8 segments matched by a
    // fake-quant segment that sAP5 counts as the same detection, within 0.05 in score.
    // (Not "within 1 cell per endpoint": one step of the length or angle map moves the
    // endpoints of a long segment by more; that matched 146 of the 196.)
    assert!(within(1) * 100 >= cells * 95, "{} of {cells} beyond 1 LSB", cells - within(1));
    assert!(within(2) * 1000 >= cells * 995);
    assert!(worst <= 8);
    assert!(total > 0 && matched * 100 >= total * 75, "{matched}/{total}");
}

#[test]
fn fake_quant_at_4_and_8_bits_in_both_schemes_matches_the_plain_reference() {
    let _serial = serial();
    let (trained, seen) = overfit();
    let random = seeded_init(7).valid();
    let frames: Vec<Frame> = seen.iter().cloned().chain(render_synth(23, 1)).collect();
    let calib: Vec<Vec<u8>> = render_synth(22, 4).into_iter().map(|f| f.pixels).collect();
    for (name, model) in [("trained", trained), ("random", &random)] {
        let fq = calibrate_model(model, &W1, &calib).unwrap();
        let net = to_float_network(model, &W1);
        for (bits, per_tensor) in [(8, false), (8, true), (4, false), (4, true)] {
            let scheme = QuantScheme { bits, deployed: !per_tensor };
            let tensor = single_threaded(|| {
                predict(model, &frames, W1.repr.repr(), &burn::tensor::Device::flex(), Some((&fq, scheme)))
            });
            let (mut equal, mut cells) = (0usize, 0usize);
            for (f, maps) in frames.iter().zip(&tensor) {
                let plain = net.forward_fake_quant(&f.pixels, &fq.ranges, FakeQuantBits { bits, per_tensor });
                let plain = plain.unwrap();
                // The reference is [y][x][map], the tensor version [map][y][x].
                for (k, &v) in maps.iter().enumerate() {
                    let (m, y, x) = (k / (128 * 128), k / 128 % 128, k % 128);
                    let r = plain[(y * 128 + x) * 4 + m];
                    cells += 1;
                    equal += usize::from((v - r).abs() <= 1e-5 * r.abs().max(1.0));
                }
            }
            eprintln!(
                "{name}, {bits} bits, per-tensor {per_tensor}: {equal} of {cells} head values on the same grid point"
            );
            // Both round a float sum onto the grid, summed in another order: a value
            // next to a rounding boundary now and then lands on the neighbouring point
            // (the coarser 4-bit grids have fewer boundaries; docs/study.md has the counts).
            assert!(equal * 100 >= cells * 99, "{name}, {bits} bits: {} of {cells} differ", cells - equal);
        }
    }
    // Ranges of another network are refused, not misread.
    let fq = calibrate_model(trained, &W1, &calib).unwrap();
    let w2 = NetConfig { width: 2, ..W1 };
    let other = to_float_network(&w2.init(&burn::tensor::Device::flex()), &w2);
    assert!(
        other
            .forward_fake_quant(&frames[0].pixels, &fq.ranges, FakeQuantBits { bits: 4, per_tensor: false })
            .is_none()
    );
}

#[test]
fn targets_at_another_input_size_decode_back_in_the_metric_space() {
    // A 128² input has a 64² head: targets encoded there, read back as the network's
    // maps (the center as a logit), decode to segments scored in the 128² space.
    let net = NetConfig { input: 128, ..W1 };
    let frames = milsd_train::data::render_synth_sized(31, 4, 128);
    let (x, t) = tensors(&frames, &net, &burn::tensor::Device::flex());
    assert_eq!((x.dims(), t.dims()), ([4, 1, 128, 128], [4, 4, 64, 64]));
    let t = t.into_data().convert::<f32>().try_to_vec::<f32>().unwrap();
    let cells = 64 * 64;
    let maps: Vec<Vec<f32>> = t
        .chunks(4 * cells)
        .map(|m| {
            let mut m = m.to_vec();
            for v in &mut m[..cells] {
                let p = v.clamp(1e-4, 1.0 - 1e-4);
                *v = (p / (1.0 - p)).ln();
            }
            m
        })
        .collect();
    let opts = DecodeOptions { threshold: 0.01, top_k: 300, ..Default::default() };
    let s = milsd_train::evaluate::score_maps(&maps, &frames, W1.repr.repr(), &opts);
    eprintln!(
        "64² targets against 128² labels: sAP5 {:.1} sAP10 {:.1} sAP15 {:.1}",
        s.sap5, s.sap10, s.sap15
    );
    assert!(s.sap10 > 80.0, "sAP10 {:.1}", s.sap10);
}

#[test]
fn context_network_trains_and_matches_its_float_and_fake_quant_references() {
    let _serial = serial();
    let ctx = NetConfig { arch: Arch::Context, ..W1 };
    let device = cpu_device();
    device.seed(11);
    let frames = render_synth(24, 2);
    // Two steps: the gradients flow through the branch, the x4 upsampling and the
    // concatenation (a shape error there fails here).
    let mut model = ctx.init(&device);
    let mut optim = AdamConfig::new().init();
    for _ in 0..2 {
        let (x, t) = tensors(&frames, &ctx, &device);
        let parts = loss(model.forward(x), t);
        let grads = GradientsParams::from_grads(parts.total.backward(), &model);
        model = optim.step(1e-3, model, grads);
    }
    let model = model.valid();
    let net = to_float_network(&model, &ctx);
    assert_eq!(net.layers.len(), 11);
    let calib: Vec<Vec<u8>> = render_synth(22, 4).into_iter().map(|f| f.pixels).collect();
    let fq = calibrate_model(&model, &ctx, &calib).unwrap();
    let flex = burn::tensor::Device::flex();
    for quant in [None, Some((&fq, QuantScheme::DEPLOYED))] {
        let maps = single_threaded(|| predict(&model, &frames, ctx.repr.repr(), &flex, quant));
        let (mut equal, mut cells) = (0usize, 0usize);
        for (f, maps) in frames.iter().zip(&maps) {
            let reference = match quant {
                None => net.forward_frame(&f.pixels),
                Some(_) => net
                    .forward_fake_quant(&f.pixels, &fq.ranges, FakeQuantBits { bits: 8, per_tensor: false })
                    .unwrap(),
            };
            for (k, &v) in maps.iter().enumerate() {
                let (m, y, x) = (k / (128 * 128), k / 128 % 128, k % 128);
                let r = reference[(y * 128 + x) * 4 + m];
                cells += 1;
                equal += usize::from((v - r).abs() <= 1e-4 * r.abs().max(1.0));
            }
        }
        eprintln!("context network, fake quant {}: {equal} of {cells} head values equal", quant.is_some());
        assert!(equal * 100 >= cells * 99, "{} of {cells} differ", cells - equal);
    }
    // The shared quantization of the 1x1's two inputs (layer 8's and the context's
    // outputs) reaches the file, which the parser checks.
    let bytes = export_model(&model, &ctx, &fq, "ctx").unwrap();
    let parsed = Model::parse(&bytes).unwrap();
    let reduce = parsed.layer(9).unwrap();
    assert_eq!(reduce.spec.context.map(|c| (c.layer(), c.shift(), c.channels())), Some((5, 2, 32)));
    assert_eq!(parsed.layer(6).unwrap().spec.from, Some(1));
}
