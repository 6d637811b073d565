//! `milsd detect --format html`: one self-contained page (images embedded, segments as
//! SVG overlays, a score slider that hides the segments below it, ground truth beside
//! the prediction when given).

use super::detect::Seg;
use anyhow::{Context, Result};
use base64::Engine as _;
use std::fmt::Write as _;
use std::path::Path;

/// One image of the report.
pub struct Page {
    /// The image file (embedded as it is).
    pub path: std::path::PathBuf,
    /// Its size in pixels.
    pub size: (u32, u32),
    /// The detected segments, image pixels.
    pub segments: Vec<Seg>,
    /// Ground-truth segments in image pixels, when a GT file names the image.
    pub gt: Option<Vec<[f32; 4]>>,
}

/// Ground-truth entries by file name (an L-CNN label file).
pub fn read_gt(path: &Path) -> Result<Vec<milsd_eval::GtEntry>> {
    milsd_eval::read_gt(path).map_err(|e| anyhow::anyhow!("{e}"))
}

/// The ground truth of the image at `path` (matched by file name) in its pixels (the
/// file's lines are scaled from the size it declares); `None` if the file lacks it.
pub fn gt_for(gt: &[milsd_eval::GtEntry], path: &Path, (w, h): (u32, u32)) -> Option<Vec<[f32; 4]>> {
    let name = path.file_name().and_then(|n| n.to_str()).unwrap_or_default();
    let e = gt.iter().find(|e| milsd_data::labels::basename(&e.filename) == name)?;
    let (sx, sy) = (w as f64 / e.width.max(1) as f64, h as f64 / e.height.max(1) as f64);
    Some(e.lines.iter().map(|l| [l[0] * sx, l[1] * sy, l[2] * sx, l[3] * sy].map(|v| v as f32)).collect())
}

/// `text` with the five characters HTML gives a meaning escaped.
fn escape(text: &str) -> String {
    text.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
        .replace('\'', "&#39;")
}

/// The `data:` URL of an image file (the SVG output embeds its image the same way).
pub fn data_url(path: &Path) -> Result<String> {
    let bytes = std::fs::read(path).with_context(|| format!("{}: cannot read", path.display()))?;
    let ext = path.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase);
    let mime = match ext.as_deref() {
        Some("png") => "image/png",
        Some("bmp") => "image/bmp",
        Some("jpg" | "jpeg") => "image/jpeg",
        _ => "application/octet-stream",
    };
    Ok(format!("data:{mime};base64,{}", base64::engine::general_purpose::STANDARD.encode(bytes)))
}

/// An SVG panel: the image and its lines (`class` "seg" with a score, or "gt").
fn panel(out: &mut String, url: &str, (w, h): (u32, u32), lines: &[([f32; 4], Option<f32>)]) {
    let _ = write!(
        out,
        "<svg viewBox=\"0 0 {w} {h}\" preserveAspectRatio=\"xMidYMid meet\"><image href=\"{url}\" width=\"{w}\" height=\"{h}\"/>"
    );
    for (l, score) in lines {
        let _ = match score {
            Some(s) => write!(
                out,
                "<line class=\"seg\" data-score=\"{s:.4}\" x1=\"{:.2}\" y1=\"{:.2}\" x2=\"{:.2}\" y2=\"{:.2}\"/>",
                l[0], l[1], l[2], l[3]
            ),
            None => write!(
                out,
                "<line class=\"gt\" x1=\"{:.2}\" y1=\"{:.2}\" x2=\"{:.2}\" y2=\"{:.2}\"/>",
                l[0], l[1], l[2], l[3]
            ),
        };
    }
    out.push_str("</svg>");
}

const STYLE: &str = "body{font:14px system-ui,sans-serif;margin:0;background:#222;color:#eee}\
header{position:sticky;top:0;background:#111;padding:8px 12px;z-index:1}\
section{padding:8px 12px}h2{font-size:14px;font-weight:normal;margin:4px 0}\
.panels{display:flex;gap:8px;flex-wrap:wrap}figure{margin:0;flex:1 1 420px;max-width:900px}\
svg{width:100%;height:auto;display:block;background:#000}\
line{stroke-linecap:round;vector-effect:non-scaling-stroke;stroke-width:2}\
line.seg{stroke:#ffd400}line.gt{stroke:#00d060}figcaption{color:#aaa}";

/// Hides the segments below the slider's score and counts those shown.
const SCRIPT: &str = "const slider=document.getElementById('threshold');\
function update(){const t=parseFloat(slider.value);let total=0;\
document.querySelectorAll('section.image').forEach(s=>{let n=0;\
s.querySelectorAll('line.seg').forEach(l=>{const on=parseFloat(l.dataset.score)>=t;\
l.style.display=on?'':'none';if(on)n++;});s.querySelector('.count').textContent=n;total+=n;});\
document.getElementById('visible-count').textContent=total;\
document.getElementById('threshold-value').textContent=t.toFixed(2);}\
slider.addEventListener('input',update);update();";

/// The whole page; the slider starts at `start`.
pub fn html(model: &str, pages: &[Page], start: f32) -> Result<String> {
    let total: usize = pages.iter().map(|p| p.segments.len()).sum();
    let mut out = String::new();
    let _ = write!(
        out,
        "<!doctype html><html lang=\"en\"><head><meta charset=\"utf-8\"><title>MiLSD detections</title>\
         <style>{STYLE}</style></head><body><header>MiLSD · {} · <label>score ≥ \
         <input id=\"threshold\" type=\"range\" min=\"0\" max=\"1\" step=\"0.01\" value=\"{start:.2}\"> \
         <output id=\"threshold-value\">{start:.2}</output></label> · <span id=\"visible-count\">{total}</span> \
         of <span id=\"total-count\">{total}</span> segments shown</header>",
        escape(model)
    );
    for p in pages {
        let url = data_url(&p.path)?;
        let name = p.path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        let _ = write!(
            out,
            "<section class=\"image\"><h2>{} ({}×{})</h2><div class=\"panels\"><figure>",
            escape(&name),
            p.size.0,
            p.size.1
        );
        let segs: Vec<([f32; 4], Option<f32>)> =
            p.segments.iter().map(|s| ([s.x1, s.y1, s.x2, s.y2], Some(s.score))).collect();
        panel(&mut out, &url, p.size, &segs);
        let _ = write!(
            out,
            "<figcaption>prediction: <span class=\"count\">{}</span> segments shown</figcaption></figure>",
            segs.len()
        );
        if let Some(gt) = &p.gt {
            out.push_str("<figure>");
            let lines: Vec<([f32; 4], Option<f32>)> = gt.iter().map(|l| (*l, None)).collect();
            panel(&mut out, &url, p.size, &lines);
            let _ = write!(out, "<figcaption>ground truth: {} lines</figcaption></figure>", gt.len());
        }
        out.push_str("</div></section>");
    }
    let _ = writeln!(out, "<script>{SCRIPT}</script></body></html>");
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_are_escaped_and_every_segment_carries_its_score() {
        let d = std::env::temp_dir().join(format!("milsd-report-{}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        let img = d.join("a&b <c>.png");
        image::GrayImage::new(8, 6).save(&img).unwrap();
        let seg = |score| Seg { x1: 1.0, y1: 2.0, x2: 5.0, y2: 4.0, score };
        let pages = [Page {
            path: img,
            size: (8, 6),
            segments: vec![seg(0.9), seg(0.3)],
            gt: Some(vec![[0.0, 0.0, 8.0, 6.0]]),
        }];
        let page = html("m<1>", &pages, 0.25).unwrap();
        assert!(page.contains("a&amp;b &lt;c&gt;.png") && page.contains("m&lt;1&gt;"));
        assert_eq!(page.matches("class=\"seg\"").count(), 2);
        assert!(page.contains("data-score=\"0.9000\"") && page.contains("data-score=\"0.3000\""));
        assert_eq!(page.matches("class=\"gt\"").count(), 1);
        assert!(page.contains("data:image/png;base64,"));
        // Nothing is fetched: the page holds everything.
        assert!(!page.contains("src=\"http") && !page.contains("href=\"http"));
    }
}
