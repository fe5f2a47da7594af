//! Live editing: what an edit touched. The take was made from one scene; the timeline
//! now says another. Where only clips changed, the span they covered before and after
//! (with the body parts they drive) is all that needs regenerating; the rest of the
//! take stays as it is. Settings that shape the whole take (length, seed, sampler, …)
//! need the whole take again.

use std::collections::HashMap;

use super::ClipId;
use crate::body::BodyPart;
use crate::moco::scene::{ConditionKind, Scene, SceneCondition};

/// What regenerating the take of `before` under `after` needs.
#[derive(Clone, Debug, PartialEq)]
pub enum Touched {
    /// Nothing that shapes the motion changed.
    Nothing,
    /// This span (seconds) for these parts (empty: the whole body).
    Span {
        start_secs: f32,
        end_secs: f32,
        parts: Vec<BodyPart>,
    },
    /// A change to the whole take (named): only Generate makes it.
    WholeTake(String),
}

/// The parts a changed condition's motion is regenerated for: a text or speech clip's
/// own parts where it names them; paths, waypoints, keys and targets move the whole
/// body (a root that moves drags every part with it), as does a clip of default parts.
fn parts_of(c: &SceneCondition) -> Option<Vec<BodyPart>> {
    match c.kind {
        ConditionKind::Text { .. } | ConditionKind::Audio { .. } if !c.parts.is_empty() => Some(c.parts.clone()),
        _ => None,
    }
}

/// What changed between the scene a take was made from and the scene now, matching
/// conditions by the clip each came from (`*_ids[i]`: the clip of condition `i`).
pub fn touched(before: &Scene, before_ids: &[ClipId], after: &Scene, after_ids: &[ClipId]) -> Touched {
    let mut b = before.clone();
    let mut a = after.clone();
    b.conditions.clear();
    a.conditions.clear();
    if b != a {
        return Touched::WholeTake(settings_change(before, after));
    }
    if after.looped {
        return Touched::WholeTake("the scene loops: its ends must meet".into());
    }
    let old: HashMap<ClipId, &SceneCondition> = before_ids.iter().copied().zip(&before.conditions).collect();
    let new: HashMap<ClipId, &SceneCondition> = after_ids.iter().copied().zip(&after.conditions).collect();
    let mut span: Option<(f32, f32)> = None;
    let mut parts: Option<Vec<BodyPart>> = Some(Vec::new());
    let mut add = |c: &SceneCondition| {
        let (s, e) = (c.start_secs.min(c.end_secs), c.start_secs.max(c.end_secs));
        span = Some(span.map_or((s, e), |(a, b)| (a.min(s), b.max(e))));
        parts = match (parts.take(), parts_of(c)) {
            (Some(mut have), Some(more)) => {
                for p in more {
                    if !have.contains(&p) {
                        have.push(p);
                    }
                }
                Some(have)
            }
            _ => None,
        };
    };
    for (id, c) in &old {
        match new.get(id) {
            Some(n) if *n == *c => {}
            Some(n) => {
                add(c);
                add(n);
            }
            None => add(c),
        }
    }
    for (id, c) in &new {
        if !old.contains_key(id) {
            add(c);
        }
    }
    match span {
        None => Touched::Nothing,
        Some((start_secs, end_secs)) => {
            // A waypoint or key is an instant: the motion around it changes too.
            let widen = ((MIN_SPAN_SECS - (end_secs - start_secs)) / 2.0).max(0.0);
            Touched::Span {
                start_secs: (start_secs - widen).max(0.0),
                end_secs: (end_secs + widen).min(after.duration_secs),
                parts: parts.unwrap_or_default(),
            }
        }
    }
}

/// The least span regenerated around an edit (seconds).
const MIN_SPAN_SECS: f32 = 1.0;

/// Which setting changed, for the user.
fn settings_change(before: &Scene, after: &Scene) -> String {
    if before.duration_secs != after.duration_secs {
        format!(
            "the take's length changed ({:.2} s → {:.2} s)",
            before.duration_secs, after.duration_secs
        )
    } else if before.seed != after.seed {
        "the seed changed".into()
    } else if before.sampler != after.sampler || before.steps != after.steps {
        "the sampler changed".into()
    } else {
        "a scene setting changed".into()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scene() -> (Scene, Vec<ClipId>) {
        let mut s = Scene::new(20.0);
        s.conditions = vec![
            SceneCondition::text("a person walks forward", 0.0, 8.0),
            SceneCondition::text("a person waves the right hand", 8.0, 14.0),
        ];
        (s, vec![ClipId(1), ClipId(2)])
    }

    #[test]
    fn a_moved_clip_touches_where_it_was_and_where_it_is() {
        let (before, ids) = scene();
        let mut after = before.clone();
        assert_eq!(touched(&before, &ids, &after, &ids), Touched::Nothing);
        after.conditions[1].start_secs += 1.0;
        after.conditions[1].end_secs += 1.0;
        assert_eq!(
            touched(&before, &ids, &after, &ids),
            Touched::Span {
                start_secs: 8.0,
                end_secs: 15.0,
                parts: vec![]
            }
        );
        // Its own parts, where it names them.
        after.conditions[1].parts = vec![BodyPart::RightArm];
        let mut b2 = before.clone();
        b2.conditions[1].parts = vec![BodyPart::RightArm];
        match touched(&b2, &ids, &after, &ids) {
            Touched::Span { parts, .. } => assert_eq!(parts, vec![BodyPart::RightArm]),
            t => panic!("{t:?}"),
        }
    }

    #[test]
    fn added_and_removed_clips_touch_their_span_and_settings_the_whole_take() {
        let (before, ids) = scene();
        let mut after = before.clone();
        after.conditions.remove(0);
        assert!(matches!(
            touched(&before, &ids, &after, &ids[1..]),
            Touched::Span { start_secs, end_secs, .. } if start_secs == 0.0 && end_secs == 8.0
        ));
        let mut added = before.clone();
        added.conditions.push(SceneCondition::text("jump", 16.0, 30.0));
        let more = [ids.clone(), vec![ClipId(9)]].concat();
        assert!(matches!(
            touched(&before, &ids, &added, &more),
            Touched::Span { start_secs, end_secs, .. } if start_secs == 16.0 && end_secs == 20.0
        ));
        // A moved key, an instant: a second around it.
        let mut keyed = before.clone();
        keyed.conditions[1] = SceneCondition::text("a person waves the right hand", 10.0, 10.0);
        assert!(matches!(
            touched(&before, &ids, &keyed, &ids),
            Touched::Span { start_secs, end_secs, .. } if start_secs == 8.0 && end_secs == 14.0
        ));
        let mut b3 = before.clone();
        b3.conditions[1] = SceneCondition::text("a", 10.0, 10.0);
        let mut a3 = b3.clone();
        a3.conditions[1] = SceneCondition::text("b", 10.0, 10.0);
        assert!(matches!(
            touched(&b3, &ids, &a3, &ids),
            Touched::Span { start_secs, end_secs, .. } if start_secs == 9.5 && end_secs == 10.5
        ));
        let mut longer = before.clone();
        longer.duration_secs = 30.0;
        assert!(matches!(touched(&before, &ids, &longer, &ids), Touched::WholeTake(w) if w.contains("length")));
        let mut seeded = before.clone();
        seeded.seed = 5;
        assert!(matches!(touched(&before, &ids, &seeded, &ids), Touched::WholeTake(_)));
    }
}
