//! sAP against an independent Python implementation (`scripts/sap_reference.py`) on
//! random cases with ties, duplicates, reversed endpoints and empty images.

use milsd_eval::{GtEntry, PredEntry, match_files, summary};
use std::path::Path;

struct Lcg(u64);
impl Lcg {
    fn next(&mut self) -> f64 {
        self.0 = self.0.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }
}

#[test]
fn matches_the_python_reference_on_random_cases() {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../scripts/sap_reference.py");
    let dir = std::env::temp_dir().join(format!("milsd-sapref-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    for case in 0..12u64 {
        let mut r = Lcg(case + 1);
        let mut gt = Vec::new();
        let mut pred = Vec::new();
        for img in 0..(2 + case % 4) {
            let (w, h) = (200 + (r.next() * 600.0) as u32, 150 + (r.next() * 450.0) as u32);
            let n_gt = if img == 1 { 0 } else { (r.next() * 12.0) as usize };
            let lines: Vec<[f64; 4]> = (0..n_gt)
                .map(|_| [r.next() * w as f64, r.next() * h as f64, r.next() * w as f64, r.next() * h as f64])
                .collect();
            let mut pl = Vec::new();
            let mut sc = Vec::new();
            for l in &lines {
                // Near copies (some reversed, some duplicated) and noise; coarse scores tie.
                for _ in 0..(r.next() * 3.0) as usize {
                    let mut j = |v: f64| v + (r.next() - 0.5) * 8.0;
                    let p = [j(l[0]), j(l[1]), j(l[2]), j(l[3])];
                    let p = if r.next() < 0.5 { p } else { [p[2], p[3], p[0], p[1]] };
                    pl.push(p);
                    sc.push((r.next() * 5.0).round() / 5.0);
                }
            }
            for _ in 0..(r.next() * 6.0) as usize {
                pl.push([r.next() * w as f64, r.next() * h as f64, r.next() * w as f64, r.next() * h as f64]);
                sc.push((r.next() * 5.0).round() / 5.0);
            }
            let name = format!("img{img}.png");
            gt.push(GtEntry { filename: name.clone(), lines, width: w, height: h });
            pred.push(PredEntry {
                filename: format!("some/dir/{name}"),
                lines: pl,
                scores: sc,
                width: w,
                height: h,
            });
        }
        pred.reverse(); // matching is by name, not order
        let (gp, pp) = (dir.join("gt.json"), dir.join("pred.json"));
        std::fs::write(&gp, serde_json::to_vec(&gt).unwrap()).unwrap();
        std::fs::write(&pp, serde_json::to_vec(&pred).unwrap()).unwrap();
        let (_, images) = match_files(&gp, &gt, &pp, &pred, None).unwrap();
        let ours = summary(&images);
        let out = std::process::Command::new("python3")
            .arg(&script)
            .arg(&gp)
            .arg(&pp)
            .output()
            .expect("python3 runs");
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        for (k, x) in [("sAP5", ours.sap5), ("sAP10", ours.sap10), ("sAP15", ours.sap15)] {
            let y = v[k].as_f64().unwrap();
            assert!((x - y).abs() < 1e-6, "case {case} {k}: ours {x} python {y}");
        }
    }
    std::fs::remove_dir_all(&dir).ok();
}
