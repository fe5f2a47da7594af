//! Timeline resolution: which condition drives which body part at every frame, by the
//! paper's rules (appendix B):
//! - one active condition drives the whole body;
//! - text and speech together, with default parts: legs + spine follow the text, head +
//!   arms the speech;
//! - explicit parts: each condition drives the parts it names; when two claim the same
//!   part, the one naming FEWER parts wins; equal counts → the EARLIER start wins (the
//!   later one takes the part only after the earlier ends).
//!
//! (STMC's `sinc_heuristic` breaks ties the other way, in favour of the later prompt; we
//! follow the paper.) Parts nobody claims go to the active condition claiming the most
//! parts; frames with no active condition are generated unconditionally. Trajectories
//! drive the root velocity only and are handled apart.

use super::scene::{ConditionKind, Scene};
use crate::body::BodyPart;
use crate::motion::features::FEATURE_FPS;

/// The five body parts that own body-feature dims.
pub const BODY_PARTS: [BodyPart; 5] = [
    BodyPart::Legs,
    BodyPart::Spine,
    BodyPart::Head,
    BodyPart::LeftArm,
    BodyPart::RightArm,
];

/// Who drives a part at a frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Owner {
    /// Index into the scene's conditions.
    Condition(usize),
    Unconditional,
}

/// Per-frame ownership of the five body parts and of the details (hands + face).
#[derive(Clone, Debug, PartialEq)]
pub struct Assignment {
    /// `frames × 5` owners, in [`BODY_PARTS`] order.
    pub body: Vec<[Owner; 5]>,
    /// Owner of the details per frame (a speech condition or unconditional).
    pub details: Vec<Owner>,
}

/// First and one-past-last frame of a condition.
pub fn frame_span(start_secs: f32, end_secs: f32, frames: usize) -> (usize, usize) {
    let a = ((start_secs * FEATURE_FPS).round() as usize).min(frames);
    let b = ((end_secs * FEATURE_FPS).round() as usize).clamp(a, frames);
    (a, b.max((a + 1).min(frames)))
}

/// Whether conditions `text_only` / `audio_only` filter the assignment (baselines).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Modalities {
    All,
    TextOnly,
    AudioOnly,
}

/// Resolves the whole timeline.
pub fn resolve(scene: &Scene, modalities: Modalities) -> Assignment {
    let frames = scene.frames();
    let spans: Vec<(usize, usize)> = scene
        .conditions
        .iter()
        .map(|c| frame_span(c.start_secs, c.end_secs, frames))
        .collect();
    let is_text = |i: usize| matches!(scene.conditions[i].kind, ConditionKind::Text { .. });
    let is_audio = |i: usize| matches!(scene.conditions[i].kind, ConditionKind::Audio { .. });
    let usable = |i: usize| match modalities {
        Modalities::All => is_text(i) || is_audio(i),
        Modalities::TextOnly => is_text(i),
        Modalities::AudioOnly => is_audio(i),
    };
    let mut body = Vec::with_capacity(frames);
    let mut details = Vec::with_capacity(frames);
    for f in 0..frames {
        let active: Vec<usize> = (0..scene.conditions.len())
            .filter(|&i| usable(i) && spans[i].0 <= f && f < spans[i].1)
            .collect();
        details.push(
            active
                .iter()
                .copied()
                .filter(|&i| is_audio(i))
                .min_by_key(|&i| (spans[i].0, i))
                .map_or(Owner::Unconditional, Owner::Condition),
        );
        if active.is_empty() {
            body.push([Owner::Unconditional; 5]);
            continue;
        }
        if active.len() == 1 {
            body.push([Owner::Condition(active[0]); 5]);
            continue;
        }
        let any_text = active.iter().any(|&i| is_text(i));
        let any_audio = active.iter().any(|&i| is_audio(i));
        let claims: Vec<(usize, Vec<BodyPart>)> = active
            .iter()
            .map(|&i| {
                let explicit: Vec<BodyPart> = scene.conditions[i]
                    .parts
                    .iter()
                    .copied()
                    .filter(|p| BODY_PARTS.contains(p))
                    .collect();
                let parts = if !scene.conditions[i].parts.is_empty() {
                    explicit
                } else if any_text && any_audio && is_text(i) {
                    vec![BodyPart::Legs, BodyPart::Spine]
                } else if any_text && any_audio && is_audio(i) {
                    vec![BodyPart::Head, BodyPart::LeftArm, BodyPart::RightArm]
                } else {
                    BODY_PARTS.to_vec()
                };
                (i, parts)
            })
            .collect();
        let mut row = [Owner::Unconditional; 5];
        for (k, part) in BODY_PARTS.iter().enumerate() {
            let winner = claims
                .iter()
                .filter(|(_, parts)| parts.contains(part))
                .min_by_key(|(i, parts)| (parts.len(), spans[*i].0, *i))
                .or_else(|| {
                    claims
                        .iter()
                        .max_by_key(|(i, parts)| (parts.len(), std::cmp::Reverse((spans[*i].0, *i))))
                });
            if let Some((i, _)) = winner {
                row[k] = Owner::Condition(*i);
            }
        }
        body.push(row);
    }
    Assignment { body, details }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::moco::scene::{Scene, SceneCondition};
    use crate::motion::features::{body_part_dims, BODY_DIM};

    fn text(prompt: &str, a: f32, b: f32, parts: &[BodyPart]) -> SceneCondition {
        SceneCondition {
            kind: ConditionKind::Text { prompt: prompt.into() },
            start_secs: a,
            end_secs: b,
            parts: parts.to_vec(),
            cfg: None,
        }
    }

    fn audio(a: f32, b: f32) -> SceneCondition {
        SceneCondition {
            kind: ConditionKind::Audio {
                file: "speech.wav".into(),
                offset_secs: 0.0,
                gain: 1.0,
            },
            start_secs: a,
            end_secs: b,
            parts: vec![],
            cfg: None,
        }
    }

    const C0: Owner = Owner::Condition(0);
    const C1: Owner = Owner::Condition(1);
    const C2: Owner = Owner::Condition(2);
    const U: Owner = Owner::Unconditional;

    #[test]
    fn one_condition_drives_all_and_gaps_are_unconditional() {
        let mut s = Scene::new(3.0);
        s.conditions = vec![
            text("walk", 0.0, 1.0, &[BodyPart::RightArm]),
            text("wave", 2.0, 3.0, &[]),
        ];
        let a = resolve(&s, Modalities::All);
        assert_eq!(a.body.len(), 60);
        assert_eq!(a.body[5], [C0; 5], "explicit parts, but alone: whole body");
        assert_eq!(a.body[30], [U; 5]);
        assert_eq!(a.body[45], [C1; 5]);
        assert_eq!(a.details[45], U);
    }

    #[test]
    fn text_and_speech_split_the_body() {
        let mut s = Scene::new(4.0);
        s.conditions = vec![text("walk", 0.0, 4.0, &[]), audio(1.0, 3.0)];
        let a = resolve(&s, Modalities::All);
        assert_eq!(a.body[10], [C0; 5]);
        assert_eq!(a.body[30], [C0, C0, C1, C1, C1]);
        assert_eq!(a.details[30], C1);
        assert_eq!(a.details[10], U);
        // Baselines.
        assert_eq!(resolve(&s, Modalities::TextOnly).body[30], [C0; 5]);
        assert_eq!(resolve(&s, Modalities::AudioOnly).body[30], [C1; 5]);
        assert_eq!(resolve(&s, Modalities::AudioOnly).body[10], [U; 5]);
    }

    #[test]
    fn fewer_parts_win_and_ties_go_to_the_earlier_start() {
        let mut s = Scene::new(6.0);
        s.conditions = vec![
            text("walk", 0.0, 6.0, &[]),                                       // all five
            text("wave", 1.0, 5.0, &[BodyPart::RightArm, BodyPart::Head]),     // two
            text("point", 2.0, 4.0, &[BodyPart::RightArm, BodyPart::LeftArm]), // two, later
        ];
        let a = resolve(&s, Modalities::All);
        // 1–2 s: wave takes head + right arm; walk the rest.
        assert_eq!(a.body[30], [C0, C0, C1, C0, C1]);
        // 2–4 s: wave and point tie on the right arm: the earlier (wave) keeps it; point
        // still wins the left arm (two parts beat walk's five).
        assert_eq!(a.body[50], [C0, C0, C1, C2, C1]);
        // 4–5 s: point is over.
        assert_eq!(a.body[85], [C0, C0, C1, C0, C1]);
    }

    #[test]
    fn ties_leave_the_later_condition_the_part_after_the_earlier_ends() {
        let mut s = Scene::new(3.0);
        s.conditions = vec![
            text("a", 0.0, 2.0, &[BodyPart::Legs]),
            text("b", 1.0, 3.0, &[BodyPart::Legs]),
        ];
        let a = resolve(&s, Modalities::All);
        assert_eq!(a.body[30][0], C0);
        assert_eq!(a.body[45][0], C1);
    }

    #[test]
    fn one_frame_intervals_and_masks_cover_every_dim_once() {
        let mut s = Scene::new(1.0);
        s.conditions = vec![
            text("a", 0.0, 0.05, &[]),
            audio(0.05, 0.10),
            text("c", 0.05, 1.0, &[BodyPart::Legs]),
        ];
        let a = resolve(&s, Modalities::All);
        assert_eq!(a.body[0], [C0; 5]);
        assert_eq!(a.body[1], [C2, C1, C1, C1, C1]);
        assert_eq!(a.body[2], [C2; 5]);
        for row in &a.body {
            let mut count = [0u8; BODY_DIM];
            for (k, _) in row.iter().enumerate() {
                for d in body_part_dims(BODY_PARTS[k]) {
                    count[d] += 1;
                }
            }
            assert!(count.iter().all(|&c| c == 1));
        }
    }
}
