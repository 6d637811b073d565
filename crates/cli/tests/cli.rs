//! End-to-end tests of the `milsd` binary, run as a user would.

use assert_cmd::Command;
use std::path::{Path, PathBuf};

fn shared() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data")
}

fn milsd() -> Command {
    Command::cargo_bin("milsd").unwrap()
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("milsd-cli-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// A user error: non-zero exit, exactly one line on stderr, no panic or backtrace.
fn assert_one_line_error(mut cmd: Command, needle: &str) {
    let out = cmd.output().unwrap();
    assert!(!out.status.success(), "expected failure");
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(err.trim_end().lines().count(), 1, "stderr: {err}");
    assert!(err.starts_with("error: ") && err.contains(needle), "stderr: {err}");
    assert!(!err.contains("panicked") && !err.contains("backtrace"), "stderr: {err}");
}

#[test]
fn detect_on_every_photo_gives_segments_inside_the_image() {
    for name in ["building.jpg", "home.jpg", "leuvenA.jpg", "leuvenB.jpg"] {
        let p = shared().join("photos").join(name);
        let out = milsd().arg("detect").arg(&p).output().unwrap();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        let text = String::from_utf8(out.stdout).unwrap();
        assert_eq!(text.lines().count(), 1, "one image, one JSON line");
        let v: serde_json::Value = serde_json::from_str(&text).unwrap();
        let (w, h) = (v["width"].as_f64().unwrap(), v["height"].as_f64().unwrap());
        let segs = v["segments"].as_array().unwrap();
        assert!(!segs.is_empty(), "{name}: no segments");
        for s in segs {
            for (k, lim) in [("x1", w), ("y1", h), ("x2", w), ("y2", h)] {
                let c = s[k].as_f64().unwrap();
                assert!((0.0..=lim).contains(&c), "{name}: {k} = {c} outside 0..{lim}");
            }
            assert!((0.0..=1.0).contains(&s["score"].as_f64().unwrap()));
        }
        for k in ["preprocess", "inference", "decode"] {
            assert!(v["ms"][k].as_f64().unwrap() >= 0.0);
        }
    }
}

#[test]
fn png_and_svg_outputs_are_images_of_the_input_size() {
    let d = tmp("draw");
    let photo = shared().join("photos/home.jpg");
    let (w, h) = image::image_dimensions(&photo).unwrap();
    milsd().args(["detect", "--format", "png", "--out"]).arg(d.join("a.png")).arg(&photo).assert().success();
    assert_eq!(image::image_dimensions(d.join("a.png")).unwrap(), (w, h));
    milsd().args(["detect", "--format", "svg", "--out"]).arg(d.join("a.svg")).arg(&photo).assert().success();
    let svg = std::fs::read_to_string(d.join("a.svg")).unwrap();
    assert!(svg.starts_with("<svg") && svg.contains(&format!("width=\"{w}\" height=\"{h}\"")));
    assert!(svg.contains("<line "));
    // A directory of inputs writes one file per image into the --out directory.
    milsd()
        .args(["detect", "--format", "png", "--out"])
        .arg(d.join("all"))
        .arg(shared().join("photos"))
        .assert()
        .success();
    assert_eq!(std::fs::read_dir(d.join("all")).unwrap().count(), 4);
}

#[test]
fn lsd_baseline_writes_the_same_prediction_format() {
    let d = tmp("lsd");
    let photo = shared().join("photos/building.jpg");
    milsd()
        .args(["detect", "--method", "lsd", "--format", "lcnn", "--out"])
        .arg(d.join("p.json"))
        .arg(&photo)
        .assert()
        .success();
    let v: serde_json::Value = serde_json::from_slice(&std::fs::read(d.join("p.json")).unwrap()).unwrap();
    assert_eq!(v[0]["filename"], "building.jpg");
    assert_eq!(v[0]["lines"].as_array().unwrap().len(), v[0]["scores"].as_array().unwrap().len());
    assert!(!v[0]["lines"].as_array().unwrap().is_empty());
}

#[test]
fn bad_inputs_give_one_line_errors() {
    let d = tmp("bad");
    std::fs::write(d.join("corrupt.jpg"), b"\xff\xd8\xff\xe0 this is not a jpeg").unwrap();
    std::fs::write(d.join("empty.png"), b"").unwrap();
    std::fs::create_dir_all(d.join("noimages")).unwrap();
    std::fs::write(d.join("noimages/readme.txt"), "x").unwrap();
    let photo = shared().join("photos/home.jpg");
    let model = milsd_cli_default_model(&d);
    let bytes = std::fs::read(&model).unwrap();
    std::fs::write(d.join("truncated.milsd"), &bytes[..bytes.len() / 2]).unwrap();
    let mut flipped = bytes.clone();
    flipped[300] ^= 0x01;
    std::fs::write(d.join("flipped.milsd"), &flipped).unwrap();

    let mut c = milsd();
    c.arg("detect").arg(d.join("corrupt.jpg"));
    assert_one_line_error(c, "corrupt.jpg");
    let mut c = milsd();
    c.arg("detect").arg(d.join("empty.png"));
    assert_one_line_error(c, "empty file");
    let mut c = milsd();
    c.arg("detect").arg(d.join("noimages"));
    assert_one_line_error(c, "no images");
    let mut c = milsd();
    c.arg("detect").arg("--model").arg(d.join("truncated.milsd")).arg(&photo);
    assert_one_line_error(c, "truncated");
    let mut c = milsd();
    c.arg("detect").arg("--model").arg(d.join("flipped.milsd")).arg(&photo);
    assert_one_line_error(c, "CRC-32");
    let mut c = milsd();
    c.args(["train", "--synth", "2", "--device", "tpu", "--out"]).arg(d.join("run"));
    if cfg!(feature = "train") {
        assert_one_line_error(c, "unknown device \"tpu\"");
    } else {
        assert_one_line_error(c, "--features train");
    }
    assert!(!d.join("run").exists(), "a refused run wrote nothing");
}

#[cfg(not(feature = "train"))]
#[test]
fn a_build_without_the_training_stack_says_how_to_get_it() {
    for sub in ["train", "train-verifier", "score-run", "study"] {
        let mut c = milsd();
        c.args([sub, "--out", "x"]);
        assert_one_line_error(c, "needs the training stack");
    }
    let mut c = milsd();
    c.args(["export", "--run", "runs/w1", "--out", "x.milsd"]);
    assert_one_line_error(c, "--features train");
    let mut c = milsd();
    c.args(["export", "--run", "runs/w1", "--onnx", "x.onnx"]);
    assert_one_line_error(c, "--features train");
    let mut c = milsd();
    c.arg("detcet");
    assert_one_line_error(c, "unknown subcommand \"detcet\"");
    let help = milsd().arg("--help").output().unwrap();
    assert!(String::from_utf8_lossy(&help.stdout).contains("--features train"));
}

fn milsd_cli_default_model(d: &Path) -> PathBuf {
    let p = d.join("default.milsd");
    milsd().args(["export", "--out"]).arg(&p).assert().success();
    p
}

#[test]
fn export_name_renames_a_model_and_keeps_everything_else() {
    let d = tmp("rename");
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/milsd-w1-v6-long.milsd");
    let photo = shared().join("photos/home.jpg");
    let detect = |model: &Path| {
        let out = milsd().arg("detect").arg(&photo).arg("--model").arg(model).output().unwrap();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        serde_json::from_slice::<serde_json::Value>(&out.stdout).unwrap()
    };
    let renamed = d.join("kitchen.milsd");
    let export = |name: &str, out: &Path| {
        let mut c = milsd();
        c.args(["export", "--model"]).arg(&src).args(["--name", name, "--out"]).arg(out);
        c
    };
    export("kitchen-w1", &renamed).assert().success();
    let (before, after) = (detect(&src), detect(&renamed));
    assert_eq!(after["model"], "kitchen-w1");
    assert_eq!(before["segments"], after["segments"]);
    assert!(!before["segments"].as_array().unwrap().is_empty());
    // Renamed back, the copy is the original file byte for byte.
    let back = d.join("back.milsd");
    let original = before["model"].as_str().unwrap().to_string();
    export(&original, &back).assert().success();
    assert_eq!(std::fs::read(&back).unwrap(), std::fs::read(&src).unwrap());

    let fresh = d.join("never.milsd");
    assert_one_line_error(export("a-name-of-twenty-four-by", &fresh), "1 to 23 bytes");
    assert_one_line_error(export("", &fresh), "1 to 23 bytes");
    assert_one_line_error(export("other", &renamed), "already exists");
    let mut onnx_only = milsd();
    onnx_only.args(["export", "--model"]).arg(&src).args(["--name", "x", "--onnx"]).arg(d.join("m.onnx"));
    assert_one_line_error(onnx_only, "give --out or --c-header");
    assert!(!fresh.exists(), "a refused export wrote nothing");
    assert_eq!(detect(&renamed)["model"], "kitchen-w1");
}

#[test]
fn export_onnx_writes_a_graph_and_its_reference_maps_and_refuses_bad_input() {
    let d = tmp("onnx");
    let photo = shared().join("photos/home.jpg");
    let (onnx, maps) = (d.join("m.onnx"), d.join("maps.npy"));
    milsd()
        .args(["export", "--onnx"])
        .arg(&onnx)
        .arg("--reference")
        .arg(&photo)
        .arg("--reference-out")
        .arg(&maps)
        .assert()
        .success();
    // A protobuf ModelProto: field 1 (ir_version) = 7 first.
    assert_eq!(std::fs::read(&onnx).unwrap()[..2], [0x08, 0x07]);
    let npy = std::fs::read(&maps).unwrap();
    let header = u16::from_le_bytes([npy[8], npy[9]]) as usize;
    assert_eq!(&npy[..8], b"\x93NUMPY\x01\x00");
    assert!(String::from_utf8_lossy(&npy[10..10 + header]).contains("'shape': (1, 4, 128, 128)"));
    assert_eq!((10 + header) % 64, 0);
    assert_eq!(npy.len(), 10 + header + 4 * 4 * 128 * 128);

    std::fs::write(d.join("corrupt.jpg"), b"\xff\xd8\xff\xe0 not a jpeg").unwrap();
    let bytes = std::fs::read(milsd_cli_default_model(&d)).unwrap();
    std::fs::write(d.join("truncated.milsd"), &bytes[..bytes.len() / 3]).unwrap();
    let fresh = d.join("new.onnx");
    let mut c = milsd();
    c.args(["export", "--onnx"]).arg(&fresh).arg("--model").arg(d.join("truncated.milsd"));
    assert_one_line_error(c, "truncated.milsd");
    let mut c = milsd();
    c.args(["export", "--onnx"]).arg(&fresh).arg("--reference").arg(d.join("corrupt.jpg"));
    c.arg("--reference-out").arg(d.join("r.npy"));
    assert_one_line_error(c, "corrupt.jpg");
    assert!(!fresh.exists(), "a refused export wrote nothing");
    let mut c = milsd();
    c.args(["export", "--onnx"]).arg(&onnx);
    assert_one_line_error(c, "already exists");
}

#[test]
fn existing_outputs_are_not_overwritten_without_force() {
    let d = tmp("force");
    let out = d.join("seen.png");
    std::fs::write(&out, b"user data").unwrap();
    let photo = shared().join("photos/home.jpg");
    let mut c = milsd();
    c.args(["detect", "--format", "png", "--out"]).arg(&out).arg(&photo);
    assert_one_line_error(c, "already exists");
    assert_eq!(std::fs::read(&out).unwrap(), b"user data");
    milsd().args(["detect", "--format", "png", "--force", "--out"]).arg(&out).arg(&photo).assert().success();
    assert!(image::open(&out).is_ok());
}

#[test]
fn eval_json_is_one_object_and_bad_predictions_are_named() {
    let d = tmp("eval");
    let gt = d.join("gt.json");
    std::fs::write(&gt, r#"[{"filename":"a.png","lines":[[0,0,100,0]],"width":128,"height":128}]"#).unwrap();
    let pred = d.join("pred.json");
    std::fs::write(
        &pred,
        r#"[{"filename":"dir/a.png","lines":[[0,0,100,0]],"scores":[0.9],"width":128,"height":128}]"#,
    )
    .unwrap();
    let out = milsd().args(["eval", "--json", "--gt"]).arg(&gt).arg("--pred").arg(&pred).output().unwrap();
    assert!(out.status.success());
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["sAP10"], 100.0);
    assert_eq!((v["images"].as_u64(), v["gt"].as_u64(), v["pred"].as_u64()), (Some(1), Some(1), Some(1)));
    // A false positive ranked above the true one: the oracle re-ranks it below.
    std::fs::write(
        &pred,
        r#"[{"filename":"a.png","lines":[[0,60,100,60],[0,0,100,0]],"scores":[0.9,0.1],"width":128,"height":128}]"#,
    )
    .unwrap();
    let run = |extra: &[&str]| {
        let out =
            milsd().args(["eval", "--json", "--gt"]).arg(&gt).arg("--pred").arg(&pred).args(extra).output();
        serde_json::from_slice::<serde_json::Value>(&out.unwrap().stdout).unwrap()["sAP10"].as_f64().unwrap()
    };
    assert!((run(&[]) - 50.0).abs() < 1e-9);
    assert_eq!(run(&["--oracle"]), 100.0);
    // Q1/Q2 count only predictions scored at least 0.25: here the false one alone.
    let out =
        milsd().args(["eval", "--json", "--coverage", "--gt"]).arg(&gt).arg("--pred").arg(&pred).output();
    let v: serde_json::Value = serde_json::from_slice(&out.unwrap().stdout).unwrap();
    let c = &v["coverage"];
    assert_eq!((c["Q1"].as_f64(), c["Q2"].as_f64()), (Some(0.0), Some(0.0)));
    assert_eq!((c["gt_cells"].as_u64(), c["pred_cells"].as_u64()), (Some(101), Some(101)));
    std::fs::write(&pred, r#"[{"filename":"b.png","lines":[],"scores":[],"width":128,"height":128}]"#)
        .unwrap();
    let mut c = milsd();
    c.args(["eval", "--gt"]).arg(&gt).arg("--pred").arg(&pred);
    assert_one_line_error(c, "image b.png: not in the ground truth");
    std::fs::write(
        &pred,
        r#"[{"filename":"a.png","lines":[[0,0,1,1]],"scores":[],"width":128,"height":128}]"#,
    )
    .unwrap();
    let mut c = milsd();
    c.args(["eval", "--gt"]).arg(&gt).arg("--pred").arg(&pred);
    assert_one_line_error(c, "0 scores for 1 lines");
}

#[test]
fn memory_json_reports_plain_and_streamed_peaks() {
    let out = milsd().args(["memory", "--json"]).output().unwrap();
    assert!(out.status.success());
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    // W=1 arena 262720 + decode state 300 × 20 bytes.
    assert_eq!(v["arena_bytes"], 262_720);
    assert_eq!(v["plain_peak_bytes"], 262_720 + 6_000);
    assert_eq!(v["fits_f746"], true);
    // Streamed, one head row per band: the rings and buffers counted in
    // crates/core/tests/streaming.rs (23792) + the caller's 256² frame + decode state.
    assert_eq!(v["streamed_arena_bytes"], 23_792);
    assert_eq!(v["streamed_peak_bytes"], 23_792 + 65_536 + 6_000);
    // TTA: the accumulator (128²·4 i16) replaces the decoder's rows and ranking keys.
    assert_eq!(v["streamed_peak_tta_bytes"], 23_792 - 1_536 + 512 - 1_200 + 131_072 + 65_536 + 6_000);
    let band4 = milsd().args(["memory", "--json", "--band", "4"]).output().unwrap();
    let v4: serde_json::Value = serde_json::from_slice(&band4.stdout).unwrap();
    assert!(v4["streamed_peak_bytes"].as_u64() > v["streamed_peak_bytes"].as_u64());
}

#[test]
fn memory_json_of_the_w4_long_lines_model_fits_the_f746_one_view_and_the_h7_with_tta() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/milsd-w4-v6-long.milsd");
    let out = milsd().arg("memory").arg(&path).arg("--json").output().unwrap();
    assert!(out.status.success());
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["arena_bytes"], 1_050_880);
    assert_eq!(v["fits_h7"], false);
    // The rings of crates/core/tests/streaming.rs's W=4 d321 hand count (117424, with 300
    // ranking keys) and 100 keys more: the model links pieces, so the decoder ranks 400
    // peaks for 300 segments; + the caller's 256² frame + a segment buffer of 400: the
    // F746 one view.
    assert_eq!(v["decode_state_bytes"], 400 * 20);
    assert_eq!(v["streamed_arena_bytes"], 117_424 + 100 * 4);
    assert_eq!(v["streamed_peak_bytes"], 117_824 + 65_536 + 8_000);
    // TTA: the accumulator replaces the decoder's rows and ranking keys (as at W=1).
    assert_eq!(v["streamed_peak_tta_bytes"], 117_824 - 1_536 + 512 - 1_600 + 131_072 + 65_536 + 8_000);
    // With the verifier's buffers: 320320, which leaves the F746 (327680) less than a
    // stack; firmware/ci.sh runs it on the H7.
    assert_eq!(v["streamed_peak_tta_verify_bytes"], 320_320);
}

#[test]
fn every_subcommand_has_help_with_examples() {
    let training: &[&str] =
        if cfg!(feature = "train") { &["train", "train-verifier", "score-run", "study"] } else { &[] };
    for &sub in ["detect", "eval", "pseudo-label", "synth", "export", "frame", "memory", "bench"]
        .iter()
        .chain(training)
    {
        let out = milsd().args([sub, "--help"]).output().unwrap();
        assert!(out.status.success(), "{sub}");
        let text = String::from_utf8_lossy(&out.stdout);
        assert!(text.contains("Example"), "{sub} --help has no examples:\n{text}");
    }
}

#[cfg(feature = "train")]
#[test]
fn train_verifier_writes_a_model_that_detect_verify_uses() {
    let d = tmp("verifier");
    let out = d.join("v.milsd");
    let status = milsd()
        .args(["train-verifier", "--synth", "6", "--epochs", "2", "--candidates", "50", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert!(status.status.success(), "{}", String::from_utf8_lossy(&status.stderr));
    let bytes = std::fs::read(&out).unwrap();
    let model = milsd_core::Model::parse(&bytes).unwrap();
    assert_eq!(model.verifier().map(|v| v.candidates), Some(50));
    // It is not overwritten without --force.
    let mut again = milsd();
    again.args(["train-verifier", "--synth", "2", "--out"]).arg(&out);
    assert_one_line_error(again, "exists");
    let photo = shared().join("photos/building.jpg");
    let det = milsd().arg("detect").arg(&photo).args(["--verify", "--model"]).arg(&out).output().unwrap();
    assert!(det.status.success(), "{}", String::from_utf8_lossy(&det.stderr));
    let v: serde_json::Value = serde_json::from_slice(&det.stdout).unwrap();
    let n = v["segments"].as_array().unwrap().len();
    assert!(n > 0 && n <= 50, "{n}");
    // A model without the section: --verify says so.
    let mut plain = bytes.clone();
    plain.truncate(plain.len() - 4);
    plain[19] = 0;
    let crc = milsd_core::format::crc32(&plain);
    plain.extend_from_slice(&crc.to_le_bytes());
    let bare = d.join("bare.milsd");
    std::fs::write(&bare, &plain).unwrap();
    let mut c = milsd();
    c.arg("detect").arg(&photo).args(["--verify", "--model"]).arg(&bare);
    assert_one_line_error(c, "has no LoI verifier section");
}

#[cfg(feature = "train")]
#[test]
fn resume_trains_on_the_images_the_run_started_with() {
    let d = tmp("resume");
    let s = d.join("scenes");
    assert!(milsd().args(["synth", "--count", "3", "--out"]).arg(&s).output().unwrap().status.success());
    let run = d.join("run");
    let start = milsd()
        .args(["train", "--synth", "2", "--epochs", "2", "--epoch-samples", "1", "--batch", "1"])
        .args(["--qat-epochs", "0", "--max-steps", "1", "--heldout", "0", "--lcnn"])
        .arg(s.join("train.json"))
        .arg("--images")
        .arg(s.join("images"))
        .arg("--out")
        .arg(&run)
        .output()
        .unwrap();
    assert!(start.status.success(), "{}", String::from_utf8_lossy(&start.stderr));
    let recorded: serde_json::Value =
        serde_json::from_slice(&std::fs::read(run.join("data.json")).unwrap()).unwrap();
    assert!(recorded["lcnn"].as_str().unwrap().ends_with("train.json"));
    // Other images on resume are refused; no data options resume on the recorded ones.
    let mut other = milsd();
    other.args(["train", "--resume", "--folder"]).arg(&d).arg("--out").arg(&run);
    assert_one_line_error(other, "this run trains on other images");
    let resumed =
        milsd().args(["train", "--resume", "--max-steps", "1", "--out"]).arg(&run).output().unwrap();
    assert!(resumed.status.success(), "{}", String::from_utf8_lossy(&resumed.stderr));
    let err = String::from_utf8_lossy(&resumed.stderr);
    assert!(err.contains("training on 3 labelled images"), "{err}");
}

#[cfg(feature = "train")]
#[test]
fn train_distills_a_teachers_maps_on_photos_and_resumes() {
    let d = tmp("distill");
    let run = d.join("run");
    let models = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models");
    let teacher = d.join("teacher.milsd");
    std::fs::copy(models.join("milsd-w1-v6.milsd"), &teacher).unwrap();
    let train = |out: &Path| {
        let mut c = milsd();
        c.args(["train", "--synth", "2", "--epochs", "2", "--epoch-samples", "2", "--batch", "2"])
            .args(["--qat-epochs", "0", "--heldout", "0", "--distill"])
            .arg(shared().join("photos"))
            .arg("--teacher")
            .arg(&teacher)
            .arg("--out")
            .arg(out);
        c
    };
    let start = train(&run).args(["--distill-heldout", "leuven", "--max-steps", "1"]).output().unwrap();
    let err = String::from_utf8_lossy(&start.stderr);
    assert!(start.status.success(), "{err}");
    assert!(err.contains("2 photos with the teacher's maps"), "the leuven photos held out: {err}");
    assert!(err.contains("(2 held out) computed"), "{err}");
    assert!(run.join("teacher-maps.bin").is_file());
    let config: serde_json::Value =
        serde_json::from_slice(&std::fs::read(run.join("config.json")).unwrap()).unwrap();
    assert!(config["distill"]["teacher"].as_str().unwrap().ends_with("teacher.milsd"));
    assert_eq!(config["distill"]["heldout"][0], "leuven");
    // Other distillation options on resume are refused, as is a teacher that changed.
    let mut other = train(&run);
    other.arg("--resume");
    assert_one_line_error(other, "this run distills from other photos or another teacher");
    std::fs::copy(models.join("milsd-w1-v6-long.milsd"), &teacher).unwrap();
    let mut changed = milsd();
    changed.args(["train", "--resume", "--out"]).arg(&run);
    assert_one_line_error(changed, "the teacher changed since the run started");
    std::fs::copy(models.join("milsd-w1-v6.milsd"), &teacher).unwrap();
    let resumed = milsd().args(["train", "--resume", "--out"]).arg(&run).output().unwrap();
    let err = String::from_utf8_lossy(&resumed.stderr);
    assert!(resumed.status.success(), "{err}");
    assert!(err.contains("2 photos with the teacher's maps"), "{err}");
    assert!(err.contains("(2 held out) read from"), "the maps of the run's start: {err}");
    assert!(run.join("model.milsd").is_file());
    // A teacher of other targets than the student's, and photos all held out.
    let mut pieces = train(&d.join("pieces"));
    pieces.arg("--pieces");
    assert_one_line_error(pieces, "the distillation teacher's targets: whole lines, the student's: pieces");
    let mut none = train(&d.join("none"));
    none.args(["--distill-heldout", "photos__"]);
    assert_one_line_error(none, "--distill: no photo could be loaded (4 photos, 4 of them held out)");
    // A run without distillation does not take it on when resumed.
    let plain = d.join("plain");
    let started = milsd()
        .args([
            "train",
            "--synth",
            "2",
            "--epochs",
            "1",
            "--epoch-samples",
            "2",
            "--batch",
            "2",
            "--max-steps",
            "1",
        ])
        .arg("--out")
        .arg(&plain)
        .output()
        .unwrap();
    assert!(started.status.success(), "{}", String::from_utf8_lossy(&started.stderr));
    let mut later = train(&plain);
    later.arg("--resume");
    assert_one_line_error(later, "this run trains without distillation");
}

#[test]
fn a_truncated_jpeg_is_an_error_and_the_other_images_still_run() {
    let d = tmp("truncated");
    let photo = std::fs::read(shared().join("photos/home.jpg")).unwrap();
    std::fs::write(d.join("a_whole.jpg"), &photo).unwrap();
    std::fs::write(d.join("b_cut.jpg"), &photo[..photo.len() / 2]).unwrap();
    let out = milsd().arg("detect").arg(&d).output().unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("b_cut.jpg") && err.contains("truncated JPEG"), "{err}");
    assert!(err.contains("1 of 2 images could not be read"), "{err}");
    let records: Vec<serde_json::Value> =
        String::from_utf8_lossy(&out.stdout).lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    assert_eq!(records.len(), 1, "the whole image was still detected");
    assert!(records[0]["image"].as_str().unwrap().ends_with("a_whole.jpg"));
    assert!(records[0].get("partial").is_none());
    // --allow-partial detects on the partial decode, says so, and marks the record.
    let out = milsd().arg("detect").arg(d.join("b_cut.jpg")).arg("--allow-partial").output().unwrap();
    assert!(out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("warning:"));
    let rec: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(rec["partial"], true);
}

#[cfg(unix)]
#[test]
fn a_symlink_loop_is_walked_once() {
    let d = tmp("loop");
    std::fs::copy(shared().join("photos/home.jpg"), d.join("home.jpg")).unwrap();
    std::os::unix::fs::symlink(".", d.join("again")).unwrap();
    let out = milsd().arg("detect").arg(&d).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert_eq!(String::from_utf8_lossy(&out.stdout).lines().count(), 1);
}

#[test]
fn sizes_out_of_range_are_refused_before_any_work() {
    for cmd in [&["detect", "x.jpg"][..], &["memory"]] {
        for top_k in ["0", "16385", "1000000000000000000"] {
            let mut c = milsd();
            c.args(cmd).args(["--top-k", top_k]);
            let out = c.output().unwrap();
            assert!(!out.status.success(), "{cmd:?} --top-k {top_k}");
            let err = String::from_utf8_lossy(&out.stderr);
            assert!(err.contains("--top-k") && !err.contains("panicked"), "{err}");
        }
    }
    let mut c = milsd();
    c.args(["detect", "--dedup", "NaN"]).arg(shared().join("photos/home.jpg"));
    assert_one_line_error(c, "--dedup");
}

#[cfg(unix)]
#[test]
fn a_closed_pipe_ends_quietly() {
    // `milsd memory | head -1`: the reader is gone before milsd writes; the run ends
    // with status 0 and nothing on stderr.
    let mut child = std::process::Command::new(assert_cmd::cargo::cargo_bin("milsd"))
        .args(["memory"])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    drop(child.stdout.take());
    let out = child.wait_with_output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(out.stderr.is_empty(), "{}", String::from_utf8_lossy(&out.stderr));
}

fn pseudo_label(photos: &Path, out: &Path, extra: &[&str]) -> std::process::Output {
    milsd()
        .arg("pseudo-label")
        .arg(photos)
        .args(["--views", "4", "--threads", "2", "--heldout", "home", "--out"])
        .arg(out)
        .args(extra)
        .output()
        .unwrap()
}

#[test]
fn pseudo_labels_are_a_dataset_deterministic_and_resumable() {
    let d = tmp("pseudo");
    let photos = shared().join("photos");
    let first = pseudo_label(&photos, &d.join("a"), &[]);
    assert!(first.status.success(), "{}", String::from_utf8_lossy(&first.stderr));
    let read = |p: PathBuf| -> Vec<serde_json::Value> {
        serde_json::from_slice(&std::fs::read(p).unwrap()).unwrap()
    };
    let (train, held) = (read(d.join("a/train.json")), read(d.join("a/heldout.json")));
    assert_eq!((train.len(), held.len()), (3, 1));
    assert!(held[0]["filename"].as_str().unwrap().contains("home"));
    let mut lines = 0;
    for e in train.iter().chain(&held) {
        let name = e["filename"].as_str().unwrap();
        assert!(d.join("a/images").join(name).is_file(), "{name} not copied");
        let (w, h) = (e["width"].as_f64().unwrap(), e["height"].as_f64().unwrap());
        let (ls, ss) = (e["lines"].as_array().unwrap(), e["scores"].as_array().unwrap());
        assert_eq!(ls.len(), ss.len());
        for (l, s) in ls.iter().zip(ss) {
            let l: Vec<f64> = l.as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
            assert!(l[0] >= 0.0 && l[2] >= 0.0 && l[0] <= w && l[2] <= w && l[1] <= h && l[3] <= h, "{l:?}");
            let s = s.as_f64().unwrap();
            assert!(s > 0.0 && s <= 1.0, "{s}");
        }
        lines += ls.len();
    }
    assert!(lines > 100, "{lines} lines on four photos");
    // The same settings give the same labels; an interrupted run resumes to them.
    let b = d.join("b");
    assert!(pseudo_label(&photos, &b, &[]).status.success());
    let same = |p: &Path, q: &Path| std::fs::read(p).unwrap() == std::fs::read(q).unwrap();
    assert!(same(&d.join("a/train.json"), &b.join("train.json")), "labels differ between two runs");
    let log = std::fs::read_to_string(b.join("progress.jsonl")).unwrap();
    let kept: Vec<&str> = log.lines().take(2).collect();
    std::fs::write(b.join("progress.jsonl"), format!("{}\n{{\"filename\": \"cut", kept.join("\n"))).unwrap();
    assert!(pseudo_label(&photos, &b, &[]).status.success());
    assert!(same(&d.join("a/train.json"), &b.join("train.json")), "a resumed run labels differently");
    // Other settings, or a directory that is not a dataset, are refused.
    let mut other = milsd();
    other.arg("pseudo-label").arg(&photos).args(["--views", "5", "--out"]).arg(d.join("a"));
    assert_one_line_error(other, "other settings");
    std::fs::create_dir_all(d.join("mine")).unwrap();
    std::fs::write(d.join("mine/notes.txt"), "mine").unwrap();
    let mut foreign = milsd();
    foreign.arg("pseudo-label").arg(&photos).arg("--out").arg(d.join("mine"));
    assert_one_line_error(foreign, "not a pseudo-label dataset");
    assert_eq!(std::fs::read_to_string(d.join("mine/notes.txt")).unwrap(), "mine");
    // A bad model is refused before the output directory is made.
    std::fs::write(d.join("bad.milsd"), b"not a model").unwrap();
    let mut bad_model = milsd();
    bad_model
        .arg("pseudo-label")
        .arg(&photos)
        .args(["--teacher", "model", "--model"])
        .arg(d.join("bad.milsd"));
    bad_model.arg("--out").arg(d.join("never"));
    assert_one_line_error(bad_model, "bad.milsd");
    assert!(!d.join("never").exists());
    // The labels are also a prediction file: scored against themselves, sAP is 100.
    let eval = milsd()
        .args(["eval", "--json", "--gt"])
        .arg(d.join("a/train.json"))
        .arg("--pred")
        .arg(d.join("a/train.json"))
        .output()
        .unwrap();
    let v: serde_json::Value = serde_json::from_slice(&eval.stdout).unwrap();
    assert!(v["sAP10"].as_f64().unwrap() > 99.0, "{v}");
    #[cfg(feature = "train")]
    {
        let run = milsd()
            .args(["train", "--synth", "0", "--epochs", "1", "--epoch-samples", "1", "--batch", "1"])
            .args(["--qat-epochs", "0", "--max-steps", "1", "--heldout", "0", "--pseudo"])
            .arg(d.join("a"))
            .arg("--out")
            .arg(d.join("run"))
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&run.stderr);
        assert!(run.status.success() && err.contains("3 pseudo-labelled photos"), "{err}");
    }
}

#[test]
fn textured_scenes_come_from_photos_and_carry_labels() {
    let d = tmp("textured");
    let out = milsd()
        .args(["synth", "--count", "3", "--textures"])
        .arg(shared().join("photos"))
        .arg("--out")
        .arg(d.join("s"))
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success() && err.contains("texture patches"), "{err}");
    let entries: Vec<serde_json::Value> =
        serde_json::from_slice(&std::fs::read(d.join("s/train.json")).unwrap()).unwrap();
    assert_eq!(entries.len(), 3);
    assert!(entries.iter().map(|e| e["lines"].as_array().unwrap().len()).sum::<usize>() > 0);
    // A photo folder without any edge-free patch is named.
    let flat = d.join("flat");
    std::fs::create_dir_all(&flat).unwrap();
    // Stripes: every patch holds straight edges.
    image::GrayImage::from_fn(200, 200, |x, _| image::Luma([if (x / 16) % 2 == 0 { 30 } else { 220 }]))
        .save(flat.join("stripes.png"))
        .unwrap();
    let mut none = milsd();
    none.args(["synth", "--count", "1", "--textures"]).arg(&flat).arg("--out").arg(d.join("t"));
    assert_one_line_error(none, "no texture patch");
}

#[test]
fn the_html_report_holds_every_segment_and_the_ground_truth() {
    let d = tmp("html");
    let york = shared().join("york-urban");
    let image = york.join("images/P1020171.jpg");
    let page = d.join("r.html");
    let out = milsd()
        .arg("detect")
        .arg(&image)
        .args(["--format", "html", "--gt"])
        .arg(york.join("manhattan.json"))
        .arg("--out")
        .arg(&page)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let html = std::fs::read_to_string(&page).unwrap();
    // The same segments as the JSON output at the html threshold, each with its score.
    let json = milsd().arg("detect").arg(&image).args(["--threshold", "0.05"]).output().unwrap();
    let v: serde_json::Value = serde_json::from_slice(&json.stdout).unwrap();
    let segs = v["segments"].as_array().unwrap();
    assert_eq!(html.matches("class=\"seg\"").count(), segs.len());
    assert!(html.contains(&format!("data-score=\"{:.4}\"", segs[0]["score"].as_f64().unwrap())));
    let gt: Vec<serde_json::Value> =
        serde_json::from_slice(&std::fs::read(york.join("manhattan.json")).unwrap()).unwrap();
    let lines =
        gt.iter().find(|e| e["filename"] == "P1020171.jpg").unwrap()["lines"].as_array().unwrap().len();
    assert_eq!(html.matches("class=\"gt\"").count(), lines);
    let mut no_html = milsd();
    no_html.arg("detect").arg(&image).arg("--gt").arg(york.join("manhattan.json"));
    assert_one_line_error(no_html, "needs --format html");
    let mut no_out = milsd();
    no_out.arg("detect").arg(&image).args(["--format", "html"]);
    assert_one_line_error(no_out, "needs --out FILE");
}

/// A tiny labelled dataset (`milsd synth`) for the studies' end-to-end runs.
#[cfg(feature = "train")]
fn tiny_scenes(d: &Path) -> PathBuf {
    let s = d.join("scenes");
    assert!(milsd().args(["synth", "--count", "10", "--out"]).arg(&s).output().unwrap().status.success());
    s
}

/// `milsd study NAME` on the tiny dataset: one 2-sample epoch per model, 2 images held out.
#[cfg(feature = "train")]
fn study(name: &str, scenes: &Path, out: &Path, seed: &str, extra: &[&str]) -> std::process::Output {
    milsd()
        .args(["study", name, "--synth", "2", "--samples", "2", "--batch", "2", "--heldout", "2"])
        .args(["--seed", seed])
        .args(extra)
        .arg("--lcnn")
        .arg(scenes.join("train.json"))
        .arg("--images")
        .arg(scenes.join("images"))
        .arg("--out")
        .arg(out)
        .output()
        .unwrap()
}

#[cfg(feature = "train")]
fn csv_rows(path: &Path) -> Vec<Vec<String>> {
    let text = std::fs::read_to_string(path).unwrap();
    text.lines().map(csv_fields).collect()
}

/// The fields of one CSV line, quoted fields (which may hold commas) unquoted.
#[cfg(feature = "train")]
fn csv_fields(line: &str) -> Vec<String> {
    let (mut fields, mut field, mut quoted) = (Vec::new(), String::new(), false);
    let mut chars = line.chars().peekable();
    while let Some(c) = chars.next() {
        match c {
            '"' if quoted && chars.peek() == Some(&'"') => {
                field.push('"');
                chars.next();
            }
            '"' => quoted = !quoted,
            ',' if !quoted => fields.push(std::mem::take(&mut field)),
            c => field.push(c),
        }
    }
    fields.push(field);
    fields
}

#[cfg(feature = "train")]
#[test]
fn study_quant_climb_and_figures_write_their_tables_and_reuse_their_models() {
    let d = tmp("study-quant");
    let scenes = tiny_scenes(&d);
    let out = d.join("study");
    let first = study("quant", &scenes, &out, "1", &[]);
    assert!(first.status.success(), "{}", String::from_utf8_lossy(&first.stderr));
    let err = String::from_utf8_lossy(&first.stderr);
    // 3 float models and 3 x 2 schemes x 2 bit widths of QAT.
    assert_eq!(err.matches("training ").count(), 15, "{err}");
    let wide = csv_rows(&out.join("quant.csv"));
    assert_eq!(wide.len(), 1 + 3 * 2, "{wide:?}");
    assert_eq!(wide[0], ["representation", "scheme", "fp32", "int8 PTQ", "int8 QAT", "int4 PTQ", "int4 QAT"]);
    // Every map of every representation, in both schemes: 1 + 5 + 4 maps.
    let maps = csv_rows(&out.join("quant-maps.csv"));
    assert_eq!(maps.len(), 1 + 2 * 10);
    let long = std::fs::read_to_string(out.join("quant-long.csv")).unwrap();
    assert_eq!(long.lines().filter(|l| l.contains("per-channel") && l.contains(",8,")).count(), 6);
    assert!(std::fs::read_to_string(out.join("quant.md")).unwrap().contains("| v6 | per-tensor"));
    // A rerun reuses every model (same recipes) and gives the same tables.
    let again = study("quant", &scenes, &out, "1", &[]);
    assert!(again.status.success());
    assert!(!String::from_utf8_lossy(&again.stderr).contains("training "));
    assert_eq!(csv_rows(&out.join("quant-maps.csv")), maps);
    // The climb: the three float models again, then three more models and two verifiers.
    let climb = study("climb", &scenes, &out, "1", &[]);
    let err = String::from_utf8_lossy(&climb.stderr);
    assert!(climb.status.success(), "{err}");
    assert_eq!(err.matches("training ").count(), 3, "{err}");
    let steps = csv_rows(&out.join("climb.csv"));
    assert_eq!(steps.len(), 1 + 9, "{steps:?}");
    assert_eq!(steps[1][1], "v1 heatmap (int8 PTQ)");
    assert_eq!(steps[3][1], "v6 F-Clip, centre-cell decode");
    // Each step's Q1 / Q2 in percent: Q1 always (the held-out scenes have lines), Q2 a dash
    // where nothing scored 0.25.
    assert_eq!(steps[0][5], "Q1 / Q2 (score >= 0.25)");
    let share = |c: &str| c.strip_suffix(" %").and_then(|v| v.parse::<f64>().ok());
    for r in &steps[1..] {
        let (q1, q2) = r[5].split_once(" / ").unwrap();
        assert!(share(q1).is_some_and(|v| (0.0..=100.0).contains(&v)), "{r:?}");
        assert!(q2 == "–" || share(q2).is_some_and(|v| (0.0..=100.0).contains(&v)), "{r:?}");
    }
    // Steps 5 to 8 run one model through more of the pipeline.
    assert!(steps[5..9].iter().all(|r| r[2] == steps[5][2] && r[2].starts_with("climb-v6-long-")));
    assert!(steps[9][2].starts_with("climb-long-lines-"));
    let again = study("climb", &scenes, &out, "1", &[]);
    let err = String::from_utf8_lossy(&again.stderr);
    assert!(
        again.status.success() && !err.contains("training ") && !err.contains("candidates from"),
        "{err}"
    );
    assert_eq!(csv_rows(&out.join("climb.csv")), steps);
    // A --pseudo dataset none of whose photos decodes is refused before anything trains.
    let empty = d.join("no-photos");
    std::fs::create_dir_all(empty.join("images")).unwrap();
    let entry = r#"[{"filename": "bad.jpg", "lines": [[1, 1, 9, 9]], "width": 10, "height": 10}]"#;
    std::fs::write(empty.join("train.json"), entry).unwrap();
    std::fs::write(empty.join("images/bad.jpg"), b"not a JPEG").unwrap();
    let refused = study("climb", &scenes, &out, "1", &["--pseudo", empty.to_str().unwrap()]);
    let err = String::from_utf8_lossy(&refused.stderr);
    assert!(!refused.status.success() && err.contains("no pseudo-labelled photo could be loaded"), "{err}");
    assert!(!err.contains("training "), "{err}");
    // With pseudo-labelled photos (the scenes stand in for them) one step more, one model
    // more: the other models' recipes do not change.
    let with_photos = study("climb", &scenes, &out, "1", &["--pseudo", scenes.to_str().unwrap()]);
    let err = String::from_utf8_lossy(&with_photos.stderr);
    assert!(with_photos.status.success(), "{err}");
    assert_eq!(err.matches("training ").count(), 1, "{err}");
    let more = csv_rows(&out.join("climb.csv"));
    assert_eq!(more[..10], steps[..]);
    assert!(more[10][2].starts_with("climb-photos-"), "{more:?}");
    assert_eq!(more[10][1], "real photographs: pseudo-labelled, 30 % of real samples");
    // The figures reuse the float models and the climb's step 8: ground truth and five
    // columns per row.
    let photos = shared().join("photos");
    let figures =
        study("figures", &scenes, &out, "1", &["--contact", "2", "--photos", photos.to_str().unwrap()]);
    assert!(figures.status.success(), "{}", String::from_utf8_lossy(&figures.stderr));
    let err = String::from_utf8_lossy(&figures.stderr);
    assert!(!err.contains("training ") && !err.contains("candidates from"), "{err}");
    let sheet = image::open(out.join("figures.png")).unwrap();
    assert_eq!((sheet.width(), sheet.height()), (6 * 260 + 4, 2 * 260 + 4));
    assert!(image::open(out.join("contact.png")).is_ok());
    assert!(
        std::fs::read_to_string(out.join("figures.md"))
            .unwrap()
            .contains("v2 int8, v6 int8, v6 int8 + TTA, the full pipeline")
    );
}

#[cfg(feature = "train")]
#[test]
fn study_capacity_frontier_and_resolution_tables_follow_the_models() {
    let d = tmp("study-capacity");
    let scenes = tiny_scenes(&d);
    let out = d.join("study");
    let run = study("capacity", &scenes, &out, "1", &["--widths", "1,2"]);
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    let rows = csv_rows(&out.join("capacity.csv"));
    assert_eq!(rows.len(), 3);
    // The shipped W=1 network's parameter count, then W=2's.
    let params: Vec<u64> = rows[1..].iter().map(|r| r[1].parse().unwrap()).collect();
    assert_eq!(params, [24_940, 98_772]);
    assert!(image::open(out.join("capacity-loss.png")).is_ok());
    assert!(std::fs::read_to_string(out.join("capacity.md")).unwrap().contains("| 2 | 98772 |"));
    // Another seed trains other models: the loss columns change, the sizes do not.
    let other = study("capacity", &scenes, &d.join("other"), "2", &["--widths", "1"]);
    assert!(other.status.success(), "{}", String::from_utf8_lossy(&other.stderr));
    let theirs = csv_rows(&d.join("other/capacity.csv"));
    assert_eq!(theirs[1][..3], rows[1][..3]);
    assert_ne!(theirs[1][5..7], rows[1][5..7]);
    // The frontier scores both widths, one view and with TTA, with the exact plans: W=1
    // one view as `milsd memory` gives for the shipped W=1 model (the same network).
    let frontier = study("frontier", &scenes, &out, "1", &[]);
    assert!(frontier.status.success(), "{}", String::from_utf8_lossy(&frontier.stderr));
    let rows = csv_rows(&out.join("frontier.csv"));
    assert_eq!(rows.len(), 5);
    let memory: serde_json::Value =
        serde_json::from_slice(&milsd().args(["memory", "--json"]).output().unwrap().stdout).unwrap();
    assert_eq!(rows[1][4], "106037248");
    assert_eq!(rows[2][4], (4 * 106_037_248u64).to_string());
    assert_eq!(rows[1][6], memory["streamed_peak_bytes"].to_string());
    assert_eq!(rows[2][6], memory["streamed_peak_tta_bytes"].to_string());
    assert!(image::open(out.join("frontier-sram.png")).is_ok());
    // Resolution: models trained at 128² and 192² (64² and 96² grids), a quarter and
    // nine sixteenths of W=1's MACs at 256², their plans growing with the input.
    let res = study("resolution", &scenes, &out, "1", &["--sides", "128,192"]);
    assert!(res.status.success(), "{}", String::from_utf8_lossy(&res.stderr));
    let sizes = csv_rows(&out.join("resolution.csv"));
    assert_eq!(sizes.len(), 3);
    assert_eq!((sizes[1][1].as_str(), sizes[2][1].as_str()), ("64", "96"));
    assert_eq!((sizes[1][2].as_str(), sizes[2][2].as_str()), ("26509312", "59645952"));
    let peak = |r: &Vec<String>, c: usize| r[c].parse::<u64>().unwrap();
    assert!(peak(&sizes[1], 5) < peak(&sizes[2], 5) && peak(&sizes[1], 6) < peak(&sizes[2], 6));
    assert!(peak(&sizes[2], 6) < memory["streamed_peak_bytes"].as_u64().unwrap());
    assert!(image::open(out.join("resolution.png")).is_ok());
    // At 256² the resolution study's model is capacity's W=1 (the same recipe): reused
    // under its own name, not trained again, and the frontier still counts it once.
    let same = study("resolution", &scenes, &out, "1", &["--sides", "256"]);
    let err = String::from_utf8_lossy(&same.stderr);
    assert!(same.status.success() && !err.contains("training "), "{err}");
    let names: Vec<String> = std::fs::read_dir(out.join("models"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into())
        .collect();
    assert!(!names.iter().any(|n| n.starts_with("input256-")), "{names:?}");
    let at256 = csv_rows(&out.join("resolution.csv"));
    let width1 = csv_rows(&out.join("capacity.csv"));
    assert_eq!(at256[1][4], width1[1][7], "the same model, the same sAP");
    // Nothing trained in the directory: an error that says so.
    let mut empty = milsd();
    empty
        .args(["study", "frontier", "--synth", "2", "--heldout", "2", "--lcnn"])
        .arg(scenes.join("train.json"));
    empty.arg("--images").arg(scenes.join("images")).arg("--out").arg(d.join("empty"));
    let out = empty.output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(err.lines().last().unwrap().contains("no finished int8 per-channel models"), "{err}");
}
