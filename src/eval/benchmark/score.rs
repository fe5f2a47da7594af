//! Scoring the benchmark per unit (an item with all its intervals and seeds, or a
//! ground-truth clip), so that every metric gets a bootstrap interval over units and
//! MOCO − baseline differences are paired on the same resampled items
//! ([`crate::eval::bootstrap`]).

use std::collections::BTreeMap;

use super::PromptGroup;
use crate::eval::bootstrap::{self, paired_difference, percentile_interval, pooled_mean, Interval};
use crate::eval::metrics::{
    arm_speech_correlation, beat_consistency, beat_consistency_emage, frechet_distance, l1_deviation_sum, BcSettings,
    EmageBcSettings, Joints, FPS,
};
use crate::eval::table::Row;
pub use crate::eval::table::{GroupCell, Paired};

/// The metrics with intervals, in table order (keys of [`Row::intervals`]).
pub const METRICS: [&str; 11] = [
    "r1",
    "r3",
    "fid",
    "bc",
    "bc_ungated",
    "arm_r",
    "l1div",
    "mtd",
    "foot_skating",
    "grounded",
    "jitter",
];

/// FID needs two eigen-decompositions per resample: it gets at most this many.
pub const FID_RESAMPLES: usize = 200;

/// Largest lag (s) by which the arms may follow the speech in [`arm_speech_correlation`].
pub const ARM_LAG_SECS: f32 = 0.3;

/// What a unit's text interval is: its prompt's group and whether speech overlaps at
/// least half of it (MOCO's rules then split the body between them).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct TextTag {
    pub group: PromptGroup,
    pub with_speech: bool,
}

/// The raw material of one unit under one method, before embedding.
#[derive(Default)]
pub struct Unit {
    /// Text intervals (every seed): body features, caption index in the pool, tag.
    pub text_crops: Vec<Vec<f32>>,
    pub text_caption: Vec<usize>,
    pub text_tags: Vec<TextTag>,
    /// Speech intervals (every seed): local joints, onsets (s from the interval start)
    /// and the energy envelope (dB per 20 fps frame).
    pub speech: Vec<(Vec<Joints>, Vec<f32>, Vec<f32>)>,
    pub mtd: Vec<f64>,
    pub skate: Vec<f64>,
    /// Share of frames with a foot on the floor ([`crate::eval::metrics::grounded_share`]).
    pub grounded: Vec<f64>,
    pub jitter: Vec<f64>,
}

/// A unit's scores: what the statistics pool.
#[derive(Default, Clone)]
pub struct Scored {
    pub embs: Vec<Vec<f32>>,
    /// Per retrieval query (0/1) and its tag.
    pub top1: Vec<f64>,
    pub top3: Vec<f64>,
    pub tags: Vec<TextTag>,
    pub bc: Vec<f64>,
    pub bc_ungated: Vec<f64>,
    pub arm_r: Vec<f64>,
    /// L1div's sum of absolute deviations and frames over the speech intervals.
    pub l1_sum: f64,
    pub l1_frames: usize,
    pub mtd: Vec<f64>,
    pub skate: Vec<f64>,
    pub grounded: Vec<f64>,
    pub jitter: Vec<f64>,
}

impl Scored {
    /// The speech-side scores of a unit (the text side is filled after embedding).
    pub fn speech_of(u: &Unit, bc_speed: &[f32; 24]) -> Scored {
        let mut s = Scored {
            mtd: u.mtd.clone(),
            skate: u.skate.clone(),
            grounded: u.grounded.clone(),
            jitter: u.jitter.clone(),
            ..Scored::default()
        };
        for (j, onsets, energy) in &u.speech {
            s.bc.extend(beat_consistency(j, FPS, onsets, BcSettings::default()));
            s.bc_ungated.extend(beat_consistency_emage(
                j,
                FPS,
                onsets,
                bc_speed,
                EmageBcSettings::default(),
            ));
            s.arm_r.extend(arm_speech_correlation(j, energy, FPS, ARM_LAG_SECS));
            let (sum, frames) = l1_deviation_sum(j);
            s.l1_sum += sum;
            s.l1_frames += frames;
        }
        s
    }
}

/// Which text queries a retrieval statistic counts.
#[derive(Clone, Copy, Debug)]
pub struct TextFilter {
    pub group: Option<PromptGroup>,
    pub with_speech: Option<bool>,
}

impl TextFilter {
    pub const ALL: TextFilter = TextFilter {
        group: None,
        with_speech: None,
    };

    fn keeps(&self, t: &TextTag) -> bool {
        self.group.is_none_or(|g| g == t.group) && self.with_speech.is_none_or(|w| w == t.with_speech)
    }
}

/// R1 or R3 (%) of the resampled units' queries that pass `filter`.
pub fn retrieval(units: &[Scored], sample: &[usize], top3: bool, filter: TextFilter) -> Option<f64> {
    let (mut hits, mut n) = (0.0, 0usize);
    for &u in sample {
        let s = &units[u];
        let v = if top3 { &s.top3 } else { &s.top1 };
        for (h, t) in v.iter().zip(&s.tags) {
            if filter.keeps(t) {
                hits += h;
                n += 1;
            }
        }
    }
    (n > 0).then(|| 100.0 * hits / n as f64)
}

/// A metric (one of [`METRICS`]) over the resampled units.
pub fn statistic(metric: &str, units: &[Scored], sample: &[usize], reference: &[Vec<f32>]) -> Option<f64> {
    let pooled = |f: &dyn Fn(&Scored) -> &[f64]| pooled_mean(sample, &|u| f(&units[u]));
    match metric {
        "r1" => retrieval(units, sample, false, TextFilter::ALL),
        "r3" => retrieval(units, sample, true, TextFilter::ALL),
        "fid" => {
            let embs: Vec<Vec<f32>> = sample.iter().flat_map(|&u| units[u].embs.iter().cloned()).collect();
            frechet_distance(&embs, reference)
        }
        "bc" => pooled(&|s| &s.bc),
        "bc_ungated" => pooled(&|s| &s.bc_ungated),
        "arm_r" => pooled(&|s| &s.arm_r),
        "l1div" => {
            let (sum, frames) = sample.iter().fold((0.0, 0usize), |(a, b), &u| {
                (a + units[u].l1_sum, b + units[u].l1_frames)
            });
            (frames > 0).then(|| sum / frames as f64)
        }
        "mtd" => pooled(&|s| &s.mtd),
        "foot_skating" => pooled(&|s| &s.skate),
        "grounded" => pooled(&|s| &s.grounded),
        "jitter" => pooled(&|s| &s.jitter),
        _ => None,
    }
}

/// A statistic on all units and on every resample.
#[derive(Clone, Debug, Default)]
pub struct Drawn {
    pub value: Option<f64>,
    pub draws: Vec<f64>,
}

impl Drawn {
    pub fn of(units: &[Scored], resamples: &[Vec<usize>], stat: &dyn Fn(&[usize]) -> Option<f64>) -> Drawn {
        let all: Vec<usize> = (0..units.len()).collect();
        Drawn {
            value: stat(&all),
            draws: bootstrap::draws(resamples, stat),
        }
    }

    pub fn interval(&self) -> Option<Interval> {
        percentile_interval(self.value, &self.draws)
    }

    pub fn minus(&self, other: &Drawn) -> Option<Interval> {
        paired_difference(self.value, &self.draws, other.value, &other.draws)
    }
}

/// The statistics of one method (or ground-truth row) with their draws.
pub struct MethodStats {
    pub metrics: BTreeMap<&'static str, Drawn>,
    /// R1 and R3 per (group, with speech?) of [`breakdown_keys`].
    pub groups: Vec<(TextFilter, Drawn, Drawn, usize)>,
}

/// The prompt-group cells of the breakdown: each group overall, alone and with speech.
pub fn breakdown_keys() -> Vec<TextFilter> {
    PromptGroup::ALL
        .iter()
        .flat_map(|&g| {
            [None, Some(false), Some(true)].map(|w| TextFilter {
                group: Some(g),
                with_speech: w,
            })
        })
        .collect()
}

/// Every metric's draws over `resamples` (FID over the first [`FID_RESAMPLES`]).
pub fn method_stats(units: &[Scored], resamples: &[Vec<usize>], reference: &[Vec<f32>]) -> MethodStats {
    let metrics = METRICS
        .iter()
        .map(|&m| {
            let r = if m == "fid" {
                &resamples[..resamples.len().min(FID_RESAMPLES)]
            } else {
                resamples
            };
            (m, Drawn::of(units, r, &|s| statistic(m, units, s, reference)))
        })
        .collect();
    let groups = breakdown_keys()
        .into_iter()
        .map(|f| {
            let queries = units.iter().map(|u| u.tags.iter().filter(|t| f.keeps(t)).count()).sum();
            (
                f,
                Drawn::of(units, resamples, &|s| retrieval(units, s, false, f)),
                Drawn::of(units, resamples, &|s| retrieval(units, s, true, f)),
                queries,
            )
        })
        .collect();
    MethodStats { metrics, groups }
}

/// The table row of a method from its statistics.
pub fn row_of(name: &str, st: &MethodStats, wall_secs: f64, motion_secs: f64, items: usize) -> Row {
    let v = |m: &str| st.metrics.get(m).and_then(|d| d.value);
    Row {
        method: name.to_string(),
        r1: v("r1"),
        r3: v("r3"),
        fid: v("fid"),
        bc: v("bc"),
        bc_emage: v("bc_ungated"),
        arm_r: v("arm_r"),
        l1div: v("l1div"),
        mtd: v("mtd"),
        foot_skating: v("foot_skating"),
        grounded: v("grounded"),
        jitter: v("jitter"),
        wall_secs: (wall_secs > 0.0).then_some(wall_secs),
        secs_per_motion_sec: (wall_secs > 0.0).then(|| wall_secs / motion_secs.max(1e-9)),
        secs_per_item: (wall_secs > 0.0 && items > 0).then(|| wall_secs / items as f64),
        intervals: st
            .metrics
            .iter()
            .filter_map(|(k, d)| d.interval().map(|i| (k.to_string(), i)))
            .collect(),
    }
}

fn overlap_name(w: Option<bool>) -> &'static str {
    match w {
        None => "all",
        Some(false) => "alone",
        Some(true) => "with speech",
    }
}

/// The breakdown cells of one method.
pub fn group_cells(st: &MethodStats) -> Vec<GroupCell> {
    st.groups
        .iter()
        .map(|(f, r1, r3, n)| GroupCell {
            group: f.group.map_or("all", |g| g.name()).to_string(),
            overlap: overlap_name(f.with_speech).to_string(),
            queries: *n,
            r1: r1.interval(),
            r3: r3.interval(),
        })
        .collect()
}

/// `a − b` paired on the same resamples.
pub fn paired(a_name: &str, a: &MethodStats, b_name: &str, b: &MethodStats) -> Paired {
    Paired {
        method: a_name.to_string(),
        baseline: b_name.to_string(),
        metrics: a
            .metrics
            .iter()
            .filter_map(|(k, d)| b.metrics.get(k).and_then(|e| d.minus(e)).map(|i| (k.to_string(), i)))
            .collect(),
        r1_by_group: a
            .groups
            .iter()
            .zip(&b.groups)
            .map(|((f, r1a, _, n), (_, r1b, _, _))| GroupCell {
                group: f.group.map_or("all", |g| g.name()).to_string(),
                overlap: overlap_name(f.with_speech).to_string(),
                queries: *n,
                r1: r1a.minus(r1b),
                r3: None,
            })
            .collect(),
    }
}
