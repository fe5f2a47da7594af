//! The benchmark's table (the paper's Table 1 layout) as JSON rows and Markdown.

use serde::Serialize;
use serde_json::Value;

/// One row: a method (or the ground truth) and its scores; `None` where a metric does
/// not apply (no text intervals, no seams …).
#[derive(Clone, Debug, Serialize)]
pub struct Row {
    pub method: String,
    /// Motion→text R-precision top 1 / top 3 in pools of 32 captions (%).
    pub r1: Option<f64>,
    pub r3: Option<f64>,
    /// Fréchet distance of evaluator embeddings to the held-out real clips.
    pub fid: Option<f64>,
    /// Beat consistency with gated beats (0–1, [`crate::eval::metrics::beat_consistency`]).
    pub bc: Option<f64>,
    /// The old, ungated BC (0–1, [`crate::eval::metrics::beat_consistency_emage`]).
    pub bc_emage: Option<f64>,
    /// L1 diversity of local poses (m).
    pub l1div: Option<f64>,
    /// Max transition distance at seams, mean over items (cm per frame).
    pub mtd: Option<f64>,
    /// Foot-skating ratio (0–1).
    pub foot_skating: Option<f64>,
    /// Mean joint jerk (m/s³).
    pub jitter: Option<f64>,
    /// Generation time over the benchmark (s) and per second of motion.
    pub wall_secs: Option<f64>,
    pub secs_per_motion_sec: Option<f64>,
}

fn cell(v: Option<f64>, digits: usize) -> String {
    v.map(|x| format!("{x:.digits$}")).unwrap_or_else(|| "–".into())
}

/// The Markdown table with a note of how it was made (from `meta`).
pub fn markdown_table(rows: &[Row], meta: &Value) -> String {
    let mut s = String::new();
    s += "| Method | R1 ↑ | R3 ↑ | FID ↓ | BC ↑ | BC (ungated) | L1div ↑ | MTD ↓ | Foot skate ↓ | Jitter ↓ | Time (s) | s / motion-s |\n";
    s += "|---|---|---|---|---|---|---|---|---|---|---|---|\n";
    for r in rows {
        s += &format!(
            "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |\n",
            r.method,
            cell(r.r1, 1),
            cell(r.r3, 1),
            cell(r.fid, 3),
            cell(r.bc, 3),
            cell(r.bc_emage, 3),
            cell(r.l1div, 3),
            cell(r.mtd, 2),
            cell(r.foot_skating, 3),
            cell(r.jitter, 1),
            cell(r.wall_secs, 0),
            cell(r.secs_per_motion_sec, 2),
        );
    }
    let g = |k: &str| meta.get(k).cloned().unwrap_or(Value::Null);
    let steps = meta.get("model_trained_steps").cloned().unwrap_or(Value::Null);
    let ev = meta.get("evaluator").cloned().unwrap_or(Value::Null);
    s += &format!(
        "\n{} items ({} text and {} speech intervals, {:.0} s of motion per method), {} denoising steps ({} sampler), {} CPU thread(s); \
         models trained for t2m {} / s2g {} / t2v {} / s2d {} steps; evaluator {} steps (its own val R1 {} / R3 {} over {} queries). \
         R1/R3: %, each text interval's motion against its prompt and 31 other held-out captions. FID: evaluator embeddings \
         vs. {} held-out real clips. BC (0–1, σ 0.3 s; beats gated: 2.5 Hz low-passed speed minima between strokes > 0.3 m/s; the ungated column is EMAGE's raw-speed rule, which frame noise inflates) and L1div (m) over the speech intervals; MTD (cm/frame) at \
         interval seams ±0.25 s; foot skate: share of frames; jitter: m/s³. Ground-truth rows: the held-out clips \
         themselves (MTD at a pseudo-seam in their middle).\n",
        g("items"),
        g("text_intervals"),
        g("speech_intervals"),
        g("motion_secs_per_variant").as_f64().unwrap_or(0.0),
        g("steps"),
        g("sampler").as_str().unwrap_or("full"),
        g("threads"),
        steps["t2m"],
        steps["s2g"],
        steps["t2v"],
        steps["s2d"],
        ev["trained_steps"],
        cell(ev["val_r1"].as_f64().map(|x| 100.0 * x), 1),
        cell(ev["val_r3"].as_f64().map(|x| 100.0 * x), 1),
        ev["val_queries"],
        g("fid_reference_clips"),
    );
    s
}
