//! The whole CMU database (`text_motion/cmu/`): its annotation index, a split by capture
//! (CMU's duplicate trials kept on one side), and captions that match their time span.
//!
//! A KIT-ML sentence describes its whole trial, so it captions the whole trial. A CMU
//! label often lists several actions in order ("jumping jacks, side twists, bend over,
//! squats"): it is split into phrases, the trial into as many segments at the points
//! where the pose changes most ([`change_points`]), and each segment is captioned with its
//! own phrase, paraphrased into sentences ([`paraphrase`]).

use std::collections::BTreeMap;
use std::path::Path;

use serde::Deserialize;

use crate::motion::features::body_layout;

/// One trial of `cmu_text_annotations.json` (the fields the build uses).
#[derive(Clone, Debug, Default, Deserialize)]
pub struct CmuTrial {
    /// Path inside the archive, or absent (`missing_reason`).
    #[serde(default)]
    pub bvh: Option<String>,
    #[serde(default)]
    pub bvh_fps: Option<f32>,
    #[serde(default)]
    pub identical_motion_as: Option<String>,
    #[serde(default)]
    pub cmu_description: Option<String>,
    #[serde(default)]
    pub cmu_subject_description: Option<String>,
    #[serde(default)]
    pub kitml: Vec<KitMl>,
}

#[derive(Clone, Debug, Default, Deserialize)]
pub struct KitMl {
    #[serde(default)]
    pub annotations: Vec<KitAnnotation>,
}

#[derive(Clone, Debug, Default, Deserialize)]
pub struct KitAnnotation {
    pub text: String,
}

/// The annotation index, by trial id (`13_29`).
pub fn load_annotations(path: &Path) -> Result<BTreeMap<String, CmuTrial>, String> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
    serde_json::from_str(&text).map_err(|e| {
        format!(
            "{}: line {}: not a CMU annotation index ({e}); restore it from ../shared/data",
            path.display(),
            e.line()
        )
    })
}

/// Which side of the split a trial falls on.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Split {
    Train,
    Val,
    Test,
}

impl Split {
    /// The two-way split of the sources held out by clip name or by time.
    pub fn train_or_val(val: bool) -> Split {
        if val {
            Split::Val
        } else {
            Split::Train
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Split::Train => "train",
            Split::Val => "val",
            Split::Test => "test",
        }
    }
}

/// The split of a trial, decided by the capture it is (its `identical_motion_as`, else
/// itself), so a motion CMU lists twice never sits on both sides. `val_fraction` goes to
/// validation and as much again to the test split.
pub fn split_of(trial: &str, info: &CmuTrial, val_fraction: f32) -> Split {
    let capture = info.identical_motion_as.as_deref().unwrap_or(trial);
    let u = (super::labels::stable_hash(&format!("cmu:{capture}")) % 10_000) as f32 / 10_000.0;
    if u < val_fraction {
        Split::Val
    } else if u < 2.0 * val_fraction {
        Split::Test
    } else {
        Split::Train
    }
}

/// Labels that say nothing about the motion.
fn is_uninformative(label: &str) -> bool {
    let l = label.trim().to_lowercase();
    l.is_empty()
        || [
            "unknown",
            "clean",
            "bad amc",
            "motion",
            "assorted motions",
            "misc",
            "various",
        ]
        .contains(&l.as_str())
        || l.contains("cleaned")
        || l.ends_with(".amc")
        || l.contains("general subject")
        || l.starts_with("story")
        || l.starts_with("vignettes")
        || l.starts_with("various")
}

/// "JumpForward" → "jump forward"; spaces collapsed; lower case.
fn uncamel(s: &str) -> String {
    let mut out = String::new();
    let mut prev_lower = false;
    for c in s.chars() {
        if c.is_uppercase() && prev_lower {
            out.push(' ');
        }
        prev_lower = c.is_lowercase();
        out.extend(c.to_lowercase());
    }
    out.split_whitespace().collect::<Vec<_>>().join(" ")
}

/// A two-person label ("a sits, holds face in hands; b kneels, comforts a (2 subjects -
/// subject b)") is one label for two trials: keep the clauses of this trial's subject
/// ("kneels, comforts a"), with the "a"/"b" dropped.
fn own_clauses(label: &str) -> String {
    let Some(open) = label.find("(2 subjects").or_else(|| label.find("(subjects")) else {
        return label.to_string();
    };
    let me = label[open..].trim_end_matches(')').trim().chars().last().unwrap_or('a');
    let body = label[..open].trim();
    let other = if me == 'a' { 'b' } else { 'a' };
    let mut kept = Vec::new();
    for clause in body.split(';') {
        let c = clause.trim();
        let lead = c.chars().next();
        let tagged = c.len() > 2 && c.as_bytes().get(1) == Some(&b' ');
        if tagged && lead == Some(other) {
            continue;
        }
        kept.push(if tagged && lead == Some(me) {
            c[2..].to_string()
        } else {
            c.to_string()
        });
    }
    kept.join(", ")
}

/// The actions a CMU label lists, in order. A prefix before " - " is a setting
/// ("playground - forward jumps, turn around") and is kept on each phrase.
pub fn phrases(label: &str) -> Vec<String> {
    let label = own_clauses(&uncamel(label));
    let (setting, rest) = match label.split_once(" - ") {
        Some((a, b)) if !b.trim().is_empty() => (Some(a.trim().to_string()), b.to_string()),
        _ => (None, label.clone()),
    };
    let mut out = Vec::new();
    for part in rest.split([',', ';']) {
        for p in part.split(" then ") {
            let p = p.trim().trim_matches(|c: char| !c.is_alphanumeric()).trim();
            // Repeats and bookkeeping, not actions.
            if p.is_empty() || p == "repeat" || p == "etc" || p.starts_with("take ") {
                continue;
            }
            out.push(p.to_string());
        }
    }
    if out.is_empty() {
        return Vec::new();
    }
    match setting {
        // "dance - glissade, arabesque": the setting names the action itself.
        Some(s) if out.len() == 1 || s.split_whitespace().count() <= 2 => {
            out.into_iter().map(|p| format!("{p} ({s})")).collect()
        }
        _ => out,
    }
}

/// Third person singular of an English verb ("walk" → "walks", "carry" → "carries").
fn third_person(verb: &str) -> String {
    match verb {
        "be" => return "is".into(),
        "have" => return "has".into(),
        "do" => return "does".into(),
        "go" => return "goes".into(),
        _ => {}
    }
    let v = verb;
    if v.ends_with("ss")
        || v.ends_with("sh")
        || v.ends_with("ch")
        || v.ends_with('x')
        || v.ends_with('z')
        || v.ends_with('o')
    {
        format!("{v}es")
    } else if v.ends_with('y') && !v.ends_with("ay") && !v.ends_with("ey") && !v.ends_with("oy") && !v.ends_with("uy") {
        format!("{}ies", &v[..v.len() - 1])
    } else if v.ends_with('s') {
        v.to_string()
    } else {
        format!("{v}s")
    }
}

/// Present participle ("sit" → "sitting", "dance" → "dancing").
fn gerund(verb: &str) -> String {
    let v = verb;
    let b = v.as_bytes();
    let vowel = |c: u8| b"aeiou".contains(&c);
    if let Some(stem) = v.strip_suffix("ie") {
        return format!("{stem}ying");
    }
    if v.ends_with('e') && !v.ends_with("ee") && v.len() > 2 {
        return format!("{}ing", &v[..v.len() - 1]);
    }
    // One short vowel between consonants doubles the last ("sit", "hop", "run").
    let doubles = [
        "sit", "hop", "run", "jog", "skip", "step", "swim", "stop", "get", "put", "drop", "grab", "trip", "clap",
        "spin", "dig", "hit", "cut", "set", "pat", "tap", "nod", "drag", "plan", "slip", "flip", "hug", "rub", "shut",
        "swat", "pet",
    ];
    if b.len() >= 3 && doubles.contains(&v) && !vowel(b[b.len() - 1]) && vowel(b[b.len() - 2]) {
        return format!("{v}{}ing", b[b.len() - 1] as char);
    }
    format!("{v}ing")
}

/// Words that start a phrase as its verb ("walk", "sit", "pick"), in base form.
const VERBS: &[&str] = &[
    "walk",
    "run",
    "jog",
    "jump",
    "hop",
    "skip",
    "sit",
    "stand",
    "get",
    "lie",
    "lay",
    "kneel",
    "squat",
    "crouch",
    "crawl",
    "climb",
    "bend",
    "reach",
    "pick",
    "lift",
    "carry",
    "push",
    "pull",
    "throw",
    "catch",
    "kick",
    "punch",
    "box",
    "dance",
    "turn",
    "spin",
    "twist",
    "stretch",
    "balance",
    "fall",
    "trip",
    "step",
    "sidestep",
    "march",
    "sneak",
    "creep",
    "tiptoe",
    "stumble",
    "limp",
    "wave",
    "clap",
    "drink",
    "eat",
    "wash",
    "sweep",
    "mop",
    "swing",
    "hang",
    "dangle",
    "drop",
    "roll",
    "cartwheel",
    "swim",
    "play",
    "shoot",
    "dribble",
    "pass",
    "bounce",
    "look",
    "search",
    "wait",
    "rest",
    "lean",
    "duck",
    "dodge",
    "avoid",
    "navigate",
    "stop",
    "start",
    "slide",
    "skate",
    "ride",
    "drive",
    "steer",
    "open",
    "close",
    "put",
    "place",
    "move",
    "shake",
    "nod",
    "point",
    "salute",
    "bow",
    "curtsey",
    "laugh",
    "cry",
    "yawn",
    "hug",
    "swat",
    "flip",
    "stride",
    "strut",
    "swagger",
    "shuffle",
    "wander",
    "rise",
    "raise",
    "grab",
    "hold",
    "touch",
    "take",
    "sweep",
    "fight",
    "block",
    "dig",
    "chop",
    "saw",
    "hammer",
    "paint",
    "pose",
    "mime",
    "act",
    "pretend",
    "imitate",
    "perform",
    "do",
    "go",
    "come",
    "leave",
    "enter",
    "exit",
    "wipe",
    "scrub",
    "brush",
    "comb",
    "tie",
    "button",
    "zip",
    "drag",
    "row",
    "paddle",
    "ski",
    "golf",
    "bat",
    "pitch",
    "serve",
    "volley",
    "juggle",
    "stomp",
    "tap",
    "shift",
    "rotate",
    "roll",
    "somersault",
    "flap",
];

/// Sentences for one phrase of a label, as users write prompts: "jump forward" → "a
/// person jumps forward", "someone jumps forward", "jumping forward".
pub fn paraphrase(phrase: &str) -> Vec<String> {
    let p = phrase.trim().to_lowercase();
    let words: Vec<&str> = p.split_whitespace().collect();
    let Some(first) = words.first() else {
        return Vec::new();
    };
    let rest = words[1..].join(" ");
    // A verb after "and" takes the same form as the first: "sit down and get up".
    let joined = |form: &dyn Fn(&str) -> String| -> String {
        let mut out = String::new();
        let mut after_and = false;
        for w in &words[1..] {
            out.push(' ');
            if after_and && VERBS.contains(w) {
                out += &form(w);
            } else {
                out += w;
            }
            after_and = *w == "and" || *w == "then";
        }
        out
    };
    let tail3 = joined(&third_person);
    let tailg = joined(&gerund);
    // "walk", "walks", "walking", or a noun phrase ("jumping jacks", "salsa", "boxing").
    let base = if VERBS.contains(first) {
        Some(first.to_string())
    } else if let Some(b) = first.strip_suffix("ing").filter(|b| b.len() >= 2) {
        // "walking" → "walk"; "sitting" → "sit"; "dancing" → "danc" → "dance".
        let undoubled = if b.len() >= 3 && b.as_bytes()[b.len() - 1] == b.as_bytes()[b.len() - 2] {
            &b[..b.len() - 1]
        } else {
            b
        };
        let candidates = [undoubled.to_string(), b.to_string(), format!("{b}e")];
        candidates
            .into_iter()
            .find(|c| VERBS.contains(&c.as_str()))
            .filter(|_| !(rest == "jacks" || rest.starts_with("jacks ")))
    } else {
        first.strip_suffix('s').filter(|b| VERBS.contains(b)).map(String::from)
    };
    match base {
        Some(v) => vec![
            format!("a person {}{tail3}", third_person(&v)),
            format!("someone {}{tail3}", third_person(&v)),
            format!("{}{tailg}", gerund(&v)),
        ],
        None => vec![format!("a person does {p}"), format!("someone performs {p}"), p.clone()],
    }
}

/// The captions of a whole trial with a KIT-ML sentence, or the phrases of its label.
pub enum TrialText {
    /// Sentences describing the whole trial (KIT-ML, or a one-action label).
    Whole(Vec<String>),
    /// One action per phrase, in order: the trial is cut into as many segments.
    Sequence(Vec<Vec<String>>),
    /// Nothing usable.
    None,
}

/// What a trial's text says, and how it maps onto its time span.
pub fn trial_text(info: &CmuTrial) -> TrialText {
    let kit: Vec<String> = info
        .kitml
        .iter()
        .flat_map(|k| k.annotations.iter())
        .map(|a| a.text.trim().to_string())
        // One KIT-ML "sentence" (13_07) is a link to a web page, not a description.
        .filter(|t| !t.is_empty() && !t.contains("http") && !t.contains("<a "))
        .collect();
    let label = info.cmu_description.as_deref().filter(|d| !is_uninformative(d)).or(info
        .cmu_subject_description
        .as_deref()
        .filter(|d| !is_uninformative(d) && !d.contains(',')));
    let label_phrases = label.map(phrases).unwrap_or_default();
    if !kit.is_empty() {
        let mut caps = kit;
        if label_phrases.len() == 1 {
            caps.extend(paraphrase(&label_phrases[0]));
        }
        return TrialText::Whole(caps);
    }
    match label_phrases.len() {
        0 => TrialText::None,
        1 => TrialText::Whole(paraphrase(&label_phrases[0])),
        _ => TrialText::Sequence(label_phrases.iter().map(|p| paraphrase(p)).collect()),
    }
}

/// Frames of body features (`frames × 205`, 20 fps) cut into `k` segments in order, at
/// the cuts that minimise the variance within segments (optimal segmentation by dynamic
/// programming) of 5 fps descriptors: the mean and spread over ±1 s of root-relative
/// joint positions, root height and planar speed. Returns `k` frame ranges covering `0..frames`; each segment
/// is at least `min_frames` long where the clip allows. Fewer frames than `k × min_frames`
/// give equal parts.
pub fn change_points(body: &[f32], k: usize, min_frames: usize) -> Vec<std::ops::Range<usize>> {
    const BODY_DIM: usize = crate::motion::features::BODY_DIM;
    const STEP: usize = 4;
    let frames = body.len() / BODY_DIM;
    let k = k.max(1);
    let equal = |frames: usize| -> Vec<std::ops::Range<usize>> {
        (0..k).map(|i| i * frames / k..(i + 1) * frames / k).collect()
    };
    if k == 1 || frames < k * min_frames.max(1) {
        return equal(frames);
    }
    // Pose descriptors at 5 fps, then their mean and spread over ±1 s: a periodic
    // action (jumping jacks, squats) is then steady within its span, and what changes
    // at a cut is the action, not the phase of its cycle.
    let pose: Vec<Vec<f32>> = (0..frames)
        .step_by(STEP)
        .map(|t| {
            let f = &body[t * BODY_DIM..(t + 1) * BODY_DIM];
            let mut d: Vec<f32> = f[body_layout::POSITIONS].to_vec();
            d.push(f[body_layout::ROOT_HEIGHT.start] * 2.0);
            d.push(f[1].hypot(f[2]) * crate::motion::features::FEATURE_FPS);
            d
        })
        .collect();
    const HALF: usize = 5;
    let desc: Vec<Vec<f32>> = (0..pose.len())
        .map(|i| {
            let span = &pose[i.saturating_sub(HALF)..(i + HALF + 1).min(pose.len())];
            let dim = span[0].len();
            let mut out = vec![0.0f32; 2 * dim];
            for p in span {
                for j in 0..dim {
                    out[j] += p[j] / span.len() as f32;
                }
            }
            for p in span {
                for j in 0..dim {
                    out[dim + j] += (p[j] - out[j]).powi(2) / span.len() as f32;
                }
            }
            for v in &mut out[dim..] {
                *v = v.sqrt();
            }
            out
        })
        .collect();
    let n = desc.len();
    let dim = desc[0].len();
    // Prefix sums of values and squares: the SSE of any span in O(dim).
    let mut sum = vec![0.0f64; (n + 1) * dim];
    let mut sq = vec![0.0f64; n + 1];
    for (i, d) in desc.iter().enumerate() {
        let mut s2 = sq[i];
        for j in 0..dim {
            sum[(i + 1) * dim + j] = sum[i * dim + j] + d[j] as f64;
            s2 += (d[j] as f64).powi(2);
        }
        sq[i + 1] = s2;
    }
    let sse = |a: usize, b: usize| -> f64 {
        let len = (b - a) as f64;
        let mut m2 = 0.0;
        for j in 0..dim {
            let s = sum[b * dim + j] - sum[a * dim + j];
            m2 += s * s;
        }
        (sq[b] - sq[a]) - m2 / len
    };
    let min_len = (min_frames / STEP).max(1);
    // cost[s][i]: best cost of the first i descriptors in s + 1 segments.
    let inf = f64::INFINITY;
    let mut cost = vec![vec![inf; n + 1]; k];
    let mut from = vec![vec![0usize; n + 1]; k];
    for i in min_len..=n {
        cost[0][i] = sse(0, i);
    }
    for s in 1..k {
        for i in (s + 1) * min_len..=n {
            for j in s * min_len..=i - min_len {
                let c = cost[s - 1][j];
                if c == inf {
                    continue;
                }
                let v = c + sse(j, i);
                if v < cost[s][i] {
                    cost[s][i] = v;
                    from[s][i] = j;
                }
            }
        }
    }
    if cost[k - 1][n] == inf {
        return equal(frames);
    }
    let mut cuts = vec![n];
    let mut i = n;
    for s in (1..k).rev() {
        i = from[s][i];
        cuts.push(i);
    }
    cuts.push(0);
    cuts.reverse();
    cuts.windows(2)
        .map(|w| (w[0] * STEP).min(frames)..if w[1] == n { frames } else { (w[1] * STEP).min(frames) })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn labels_become_phrases_and_sentences() {
        assert_eq!(
            phrases("jumping jacks, side twists, bend over, squats"),
            ["jumping jacks", "side twists", "bend over", "squats"]
        );
        assert_eq!(
            phrases("playground - forward jumps, turn around"),
            ["forward jumps (playground)", "turn around (playground)"]
        );
        assert_eq!(phrases("JumpForward"), ["jump forward"]);
        assert_eq!(
            phrases("A sits, holds face in hands; B kneels, comforts A (2 subjects - subject B)"),
            ["kneels", "comforts a"]
        );
        assert_eq!(
            phrases("walk; B catches keys thrown by A (2 subjects - subject A)"),
            ["walk"]
        );
        assert_eq!(paraphrase("sit down and get up")[0], "a person sits down and gets up");
        assert_eq!(paraphrase("jump forward")[2], "jumping forward");
        assert_eq!(
            paraphrase("walking up and down stairs")[0],
            "a person walks up and down stairs"
        );
        assert_eq!(paraphrase("jumping jacks")[0], "a person does jumping jacks");
        assert_eq!(
            paraphrase("carry 12.5lb suitcase")[0],
            "a person carries 12.5lb suitcase"
        );
        assert_eq!(paraphrase("hop on left foot")[2], "hopping on left foot");
        assert_eq!(paraphrase("salsa")[0], "a person does salsa");
        assert!(is_uninformative("Unknown") && is_uninformative("clean"));
    }

    #[test]
    fn duplicates_share_a_side_of_the_split() {
        let a = CmuTrial::default();
        let b = CmuTrial {
            identical_motion_as: Some("83_01".into()),
            ..CmuTrial::default()
        };
        assert_eq!(split_of("83_01", &a, 0.05), split_of("122_01", &b, 0.05));
        let n = 2000;
        let held = (0..n)
            .filter(|i| split_of(&format!("{}_{}", i / 20, i % 20), &a, 0.05) != Split::Train)
            .count();
        assert!((120..280).contains(&held), "{held}");
    }

    #[test]
    fn change_points_find_a_pose_change() {
        // 60 frames standing, 100 crouched (root low, positions shifted), 40 standing.
        let dim = crate::motion::features::BODY_DIM;
        let mut body = vec![0.0f32; 200 * dim];
        for t in 0..200 {
            let f = &mut body[t * dim..(t + 1) * dim];
            let low = (60..160).contains(&t);
            f[0] = if low { 0.4 } else { 0.9 };
            for v in f[body_layout::POSITIONS].iter_mut() {
                *v = if low { 0.3 } else { 0.0 } + 0.01 * ((t * 7 % 5) as f32);
            }
        }
        let segs = change_points(&body, 3, 20);
        assert_eq!(segs.len(), 3);
        assert!((56..=64).contains(&segs[1].start), "{segs:?}");
        assert!((156..=164).contains(&segs[2].start), "{segs:?}");
        assert_eq!(segs[2].end, 200);
    }
}
