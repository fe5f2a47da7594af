//! The benchmark's tables (the paper's Table 1 layout) as JSON rows and Markdown: every
//! metric with its 95 % bootstrap interval, MOCO − each baseline paired per item, and
//! R-precision by prompt group.

use std::collections::BTreeMap;

use serde::Serialize;
use serde_json::Value;

use crate::eval::bootstrap::Interval;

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
    /// Wrist speed vs. speech envelope (−1–1, [`crate::eval::metrics::arm_speech_correlation`]).
    pub arm_r: Option<f64>,
    /// L1 diversity of local poses (m).
    pub l1div: Option<f64>,
    /// Max transition distance at seams, mean over items (cm per frame).
    pub mtd: Option<f64>,
    /// Foot-skating ratio (0–1).
    pub foot_skating: Option<f64>,
    /// Share of frames with a foot on the floor (0–1, [`crate::eval::metrics::grounded_share`]).
    #[serde(default)]
    pub grounded: Option<f64>,
    /// Mean joint jerk (m/s³).
    pub jitter: Option<f64>,
    /// Generation time over the benchmark (s), per second of motion and per item (all seeds).
    pub wall_secs: Option<f64>,
    pub secs_per_motion_sec: Option<f64>,
    pub secs_per_item: Option<f64>,
    /// 95 % bootstrap intervals by metric key (`r1`, `fid`, `bc_ungated`, …).
    pub intervals: BTreeMap<String, Interval>,
}

/// MOCO − a baseline, per metric and per prompt-group cell (R1), paired per item.
#[derive(Clone, Debug, Serialize)]
pub struct Paired {
    pub method: String,
    pub baseline: String,
    pub metrics: BTreeMap<String, Interval>,
    pub r1_by_group: Vec<GroupCell>,
}

/// One cell of the prompt-group breakdown.
#[derive(Clone, Debug, Serialize)]
pub struct GroupCell {
    pub group: String,
    /// "all", "alone" (speech overlaps under half the interval) or "with speech".
    pub overlap: String,
    pub queries: usize,
    pub r1: Option<Interval>,
    pub r3: Option<Interval>,
}

fn cell(v: Option<f64>, digits: usize) -> String {
    v.map(|x| format!("{x:.digits$}")).unwrap_or_else(|| "–".into())
}

/// `value [lo, hi]`, or the bare value without an interval.
fn with_ci(v: Option<f64>, ci: Option<&Interval>, digits: usize) -> String {
    match (v, ci) {
        (Some(x), Some(i)) => format!("{x:.digits$} [{:.digits$}, {:.digits$}]", i.lo, i.hi),
        _ => cell(v, digits),
    }
}

/// A paired difference: `Δ [lo, hi]`, bold when the interval excludes 0.
fn diff(i: Option<&Interval>, digits: usize) -> String {
    match i {
        Some(i) if i.excludes_zero() => format!("**{:+.digits$}** [{:+.digits$}, {:+.digits$}]", i.value, i.lo, i.hi),
        Some(i) => format!("{:+.digits$} [{:+.digits$}, {:+.digits$}]", i.value, i.lo, i.hi),
        None => "–".into(),
    }
}

/// Metric keys, headers and digits of the main and paired tables.
const COLUMNS: [(&str, &str, usize); 11] = [
    ("r1", "R1 ↑", 1),
    ("r3", "R3 ↑", 1),
    ("fid", "FID ↓", 3),
    ("bc", "BC ↑", 3),
    ("bc_ungated", "BC (ungated)", 3),
    ("arm_r", "Arm–speech r ↑", 3),
    ("l1div", "L1div ↑", 3),
    ("mtd", "MTD ↓", 2),
    ("foot_skating", "Foot skate ↓", 3),
    ("grounded", "Grounded", 3),
    ("jitter", "Jitter ↓", 1),
];

fn row_value(r: &Row, key: &str) -> Option<f64> {
    match key {
        "r1" => r.r1,
        "r3" => r.r3,
        "fid" => r.fid,
        "bc" => r.bc,
        "bc_ungated" => r.bc_emage,
        "arm_r" => r.arm_r,
        "l1div" => r.l1div,
        "mtd" => r.mtd,
        "foot_skating" => r.foot_skating,
        "grounded" => r.grounded,
        "jitter" => r.jitter,
        _ => None,
    }
}

/// The Markdown tables with a note of how they were made (from `meta`).
pub fn markdown_table(rows: &[Row], meta: &Value, paired: &[Paired], groups: &[(String, Vec<GroupCell>)]) -> String {
    let mut s = String::new();
    s += "| Method |";
    for (_, h, _) in COLUMNS {
        s += &format!(" {h} |");
    }
    s += " Time (s) | s / motion-s | s / item |\n|---|";
    s += &"---|".repeat(COLUMNS.len() + 3);
    s += "\n";
    for r in rows {
        s += &format!("| {} |", r.method);
        for (k, _, d) in COLUMNS {
            s += &format!(" {} |", with_ci(row_value(r, k), r.intervals.get(k), d));
        }
        s += &format!(
            " {} | {} | {} |\n",
            cell(r.wall_secs, 0),
            cell(r.secs_per_motion_sec, 2),
            cell(r.secs_per_item, 1)
        );
    }
    let g = |k: &str| meta.get(k).cloned().unwrap_or(Value::Null);
    let steps = meta.get("model_trained_steps").cloned().unwrap_or(Value::Null);
    let ev = meta.get("evaluator").cloned().unwrap_or(Value::Null);
    let boot = meta.get("bootstrap").cloned().unwrap_or(Value::Null);
    s += &format!(
        "\n{} items × {} seed(s) ({} text intervals, {} of them at least half under speech, and {} speech intervals per seed; \
         {:.0} s of motion per method), {} denoising steps ({} sampler), {} CPU thread(s); \
         models trained for t2m {} / s2g {} / t2v {} / s2d {} steps; evaluator {} steps (its own val R1 {} / R3 {} over {} queries). \
         [lo, hi]: 95 % percentile bootstrap intervals over items ({} resamples, FID {}; the speaker's row over his {} VAD segments). \
         R1/R3: %, each text interval's motion against its prompt and 31 other held-out captions. FID: evaluator embeddings \
         vs. {} held-out real clips (the text ground-truth row is its floor at this sample size). BC (0–1, σ 0.3 s; beats gated: 2.5 Hz low-passed speed minima between strokes > 0.3 m/s; \
         the ungated column is EMAGE's raw-speed rule, which frame noise inflates), arm–speech r (wrist speed vs. audio energy, arms lagging 0–0.3 s) and L1div (m) over the speech intervals; MTD (cm/frame) at \
         interval seams ±0.25 s; foot skate: share of frames; jitter: m/s³. Ground-truth rows: the held-out clips \
         themselves (MTD at a pseudo-seam in their middle).\n",
        g("items"),
        g("seeds"),
        g("text_intervals"),
        g("text_intervals_with_speech"),
        g("speech_intervals"),
        g("motion_secs_per_variant").as_f64().unwrap_or(0.0),
        g("steps"),
        g("sampler").as_str().unwrap_or("full"),
        g("threads"),
        plain(&steps["t2m"]),
        plain(&steps["s2g"]),
        plain(&steps["t2v"]),
        plain(&steps["s2d"]),
        ev["trained_steps"],
        cell(ev["val_r1"].as_f64().map(|x| 100.0 * x), 1),
        cell(ev["val_r3"].as_f64().map(|x| 100.0 * x), 1),
        ev["val_queries"],
        boot["resamples"],
        boot["fid_resamples"],
        g("speaker_segments"),
        g("fid_reference_clips"),
    );
    if !paired.is_empty() {
        s += "\n**MOCO − baseline, paired per item** (the same resampled items for both; bold: the 95 % interval excludes 0):\n\n| MOCO − |";
        for (_, h, _) in COLUMNS {
            s += &format!(" {h} |");
        }
        s += "\n|---|";
        s += &"---|".repeat(COLUMNS.len());
        s += "\n";
        for p in paired {
            s += &format!("| {} |", p.baseline);
            for (k, _, d) in COLUMNS {
                s += &format!(" {} |", diff(p.metrics.get(k), d));
            }
            s += "\n";
        }
    }
    if !groups.is_empty() {
        s += "\n**R1 / R3 by prompt group** (locomotion: the legs carry the prompt and MOCO's rules keep them with the text; \
              arms: the arms carry it and the rules give them to speech where it covers at least half the interval; \
              alone / with speech: under / at least half of the interval under speech; n: queries over all seeds):\n\n";
        let cells = &groups[0].1;
        s += "| Method |";
        for c in cells {
            s += &format!(" {} / {} (n {}) |", c.group, c.overlap, c.queries);
        }
        s += "\n|---|";
        s += &"---|".repeat(cells.len());
        s += "\n";
        for (name, cs) in groups {
            s += &format!("| {name} |");
            for c in cs {
                let r1 = with_ci(c.r1.map(|i| i.value), c.r1.as_ref(), 1);
                s += &format!(" {r1} / {} |", cell(c.r3.map(|i| i.value), 1));
            }
            s += "\n";
        }
        if !paired.is_empty() {
            s += "\nR1, MOCO − baseline by prompt group (paired per item):\n\n| MOCO − |";
            for c in cells {
                s += &format!(" {} / {} |", c.group, c.overlap);
            }
            s += "\n|---|";
            s += &"---|".repeat(cells.len());
            s += "\n";
            for p in paired {
                s += &format!("| {} |", p.baseline);
                for c in &p.r1_by_group {
                    s += &format!(" {} |", diff(c.r1.as_ref(), 1));
                }
                s += "\n";
            }
        }
    }
    s
}

/// A JSON value as a table shows it: strings without their quotes.
fn plain(v: &Value) -> String {
    v.as_str().map_or_else(|| v.to_string(), str::to_string)
}
