//! `milsd eval`.

use super::{emit, outln};
use anyhow::{Context, Result, bail};
use milsd_data::labels::read_subset;
use milsd_eval::by_length::{Bucket, DEFAULT_EDGES, DEFAULT_SCORE, by_length};
use milsd_eval::coverage::coverage;
use milsd_eval::{match_files, match_image, oracle_summary, read_gt, read_pred, sap, summary};
use std::path::PathBuf;

/// Structural AP (sAP5/10/15, L-CNN protocol, 128x128 space) of predictions against GT.
///
/// Examples:
///   milsd eval --gt york/manhattan.json --pred pred.json --subset york/split.json:test
///   milsd eval --gt gt.json --pred pred.json --json
///   milsd eval --gt gt.json --pred pred.json --report report/   PR curves + per-image counts
///   milsd eval --gt gt.json --pred pred.json --oracle    the ceiling of the candidate set
///   milsd eval --gt gt.json --pred pred.json --by-length  recall and sAP per GT length
///   milsd eval --gt gt.json --pred pred.json --coverage   Q1 (coverage), Q2 (noise suppression)
#[derive(clap::Args)]
#[command(verbatim_doc_comment)]
pub struct Args {
    /// Ground truth (L-CNN raw list: filename, lines, width, height).
    #[arg(long)]
    gt: PathBuf,
    /// Predictions (the same plus "scores"), e.g. from `milsd detect --format lcnn`.
    #[arg(long)]
    pred: PathBuf,
    /// Only these images: a JSON list of file names, or FILE:KEY (split.json:test).
    #[arg(long)]
    subset: Option<String>,
    /// Print exactly one JSON object {"sAP5", "sAP10", "sAP15", "images", "gt", "pred"}.
    #[arg(long)]
    json: bool,
    /// Write pr_sap{5,10,15}.csv, pr.png and per_image.csv (TP/FP at each threshold) here.
    #[arg(long)]
    report: Option<PathBuf>,
    /// Also score the oracle: the same candidates re-ranked by their true labels (all
    /// true positives first), the ceiling a perfect verifier could reach. With --json
    /// the object holds the oracle's figures.
    #[arg(long)]
    oracle: bool,
    /// Also report per GT length bucket (cells of the 128² grid): share of GT, recall
    /// at distance 5/10/15 over each image's top 300 (and over predictions scored at
    /// least 0.25), and sAP against that bucket's GT alone. With --json the object
    /// holds "by_length": [...].
    #[arg(long)]
    by_length: bool,
    /// Also report Q1, the share of GT line cells within 1 cell of a predicted line, and
    /// Q2, the share of predicted line cells within 1 cell of a GT line (predictions
    /// scored at least 0.25, both rasterised in the 128² grid, pooled over the images).
    /// With --json the object holds "coverage": {"Q1", "Q2", "gt_cells", "pred_cells"}.
    #[arg(long)]
    coverage: bool,
    /// Bucket edges for --by-length, ascending, comma-separated.
    #[arg(long, value_delimiter = ',', default_values_t = DEFAULT_EDGES)]
    length_edges: Vec<f64>,
}

/// Run `milsd eval`.
pub fn run(a: Args) -> Result<()> {
    let subset = a.subset.as_deref().map(read_subset).transpose()?;
    let gt = read_gt(&a.gt)?;
    let pred = read_pred(&a.pred)?;
    let (names, images) = match_files(&a.gt, &gt, &a.pred, &pred, subset.as_deref())?;
    let s = summary(&images);
    if let Some(dir) = &a.report {
        std::fs::create_dir_all(dir).with_context(|| format!("{}: cannot create", dir.display()))?;
        let mut curves = Vec::new();
        for t in [5.0, 10.0, 15.0] {
            let c = sap(&images, t);
            let mut csv = String::from("recall,precision\n");
            for (r, p) in c.recall.iter().zip(&c.precision) {
                csv.push_str(&format!("{r:.6},{p:.6}\n"));
            }
            let p = dir.join(format!("pr_sap{t}.csv"));
            std::fs::write(&p, csv).with_context(|| format!("{}: cannot write", p.display()))?;
            curves.push(c);
        }
        let mut per = String::from("image,gt,pred,tp5,fp5,tp10,fp10,tp15,fp15\n");
        for (name, img) in names.iter().zip(&images) {
            per.push_str(&format!("{name},{},{}", img.gt.len(), img.pred.len()));
            for t in [5.0, 10.0, 15.0] {
                let m = match_image(img, t);
                let tp = m.iter().filter(|x| x.1).count();
                per.push_str(&format!(",{tp},{}", m.len() - tp));
            }
            per.push('\n');
        }
        let p = dir.join("per_image.csv");
        std::fs::write(&p, per).with_context(|| format!("{}: cannot write", p.display()))?;
        crate::plot::pr_plot(&dir.join("pr.png"), &curves)?;
    }
    let o = a.oracle.then(|| oracle_summary(&images));
    let edges = &a.length_edges;
    if a.by_length
        && (edges.iter().any(|e| !e.is_finite() || *e <= 0.0) || edges.windows(2).any(|w| w[0] >= w[1]))
    {
        bail!("--length-edges must be positive and ascending, e.g. 8,17,32");
    }
    let buckets = a.by_length.then(|| by_length(&images, edges));
    let cover = a.coverage.then(|| coverage(&images, DEFAULT_SCORE));
    let mut text = String::new();
    if a.json {
        let mut v = serde_json::to_value(o.unwrap_or(s))?;
        if let Some(b) = &buckets {
            v["by_length"] = serde_json::to_value(b)?;
        }
        if let Some(c) = &cover {
            v["coverage"] = serde_json::to_value(c)?;
        }
        outln!(text, "{v}");
    } else {
        outln!(text, "images {}  gt {}  pred {}", s.images, s.gt, s.pred);
        outln!(text, "sAP5 {:.1}  sAP10 {:.1}  sAP15 {:.1}", s.sap5, s.sap10, s.sap15);
        if let Some(o) = o {
            outln!(text, "oracle sAP5 {:.1}  sAP10 {:.1}  sAP15 {:.1}", o.sap5, o.sap10, o.sap15);
        }
        if let Some(b) = &buckets {
            bucket_table(&mut text, b);
        }
        if let Some(c) = &cover {
            let pct = |q: Option<f64>| q.map_or("-".into(), |q| format!("{:.1} %", 100.0 * q));
            outln!(
                text,
                "Q1 (coverage) {}  Q2 (noise suppression) {}  ({} GT cells, {} predicted cells, score >= {DEFAULT_SCORE})",
                pct(c.q1),
                pct(c.q2),
                c.gt_cells,
                c.pred_cells
            );
        }
    }
    emit(&text)
}

/// The per-length table: recall in %, sAP as usual.
fn bucket_table(text: &mut String, buckets: &[Bucket]) {
    outln!(
        text,
        "{:<11} {:>6} {:>6}  {:>20}  {:>20}  {:>17}",
        "length",
        "gt",
        "share",
        "recall 5/10/15",
        "recall@0.25 5/10/15",
        "sAP5/10/15"
    );
    let pct = |r: [f64; 3]| format!("{:.0}/{:.0}/{:.0} %", 100.0 * r[0], 100.0 * r[1], 100.0 * r[2]);
    for b in buckets {
        let range = match b.to {
            Some(to) => format!("[{}, {})", b.from, to),
            None => format!("[{}, inf)", b.from),
        };
        outln!(
            text,
            "{range:<11} {:>6} {:>5.0}%  {:>20}  {:>20}  {:>17}",
            b.gt,
            100.0 * b.share,
            pct(b.recall),
            pct(b.recall_scored),
            format!("{:.1}/{:.1}/{:.1}", b.sap[0], b.sap[1], b.sap[2])
        );
    }
}
