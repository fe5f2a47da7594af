//! Captions and the train/validation split of the mocap sources: Bandai's file-name
//! labels, CMU's descriptions, left/right swapped for mirrored copies.

use std::collections::HashMap;
use std::path::Path;

/// FNV-1a, for a split that is stable across runs and machines.
pub(super) fn stable_hash(s: &str) -> u64 {
    s.bytes()
        .fold(0xcbf29ce484222325u64, |h, b| (h ^ b as u64).wrapping_mul(0x100000001b3))
}

pub(super) fn is_val(name: &str, fraction: f32) -> bool {
    (stable_hash(name) % 10_000) as f32 / 10_000.0 < fraction
}

/// Verb phrases (third person, gerund) for Bandai's content labels.
fn bandai_action(content: &str) -> (String, String) {
    let (verb, gerund) = match content {
        "walk" => ("walks forward", "walking forward"),
        "run" => ("runs forward", "running forward"),
        "dash" => ("dashes forward at full speed", "sprinting forward"),
        "walk-back" => ("walks backwards", "walking backwards"),
        "walk-left" => ("walks sideways to the left", "stepping sideways to the left"),
        "walk-right" => ("walks sideways to the right", "stepping sideways to the right"),
        "walk-turn-left" => ("walks while turning left", "walking and turning left"),
        "walk-turn-right" => ("walks while turning right", "walking and turning right"),
        "bow" => ("bows", "bowing"),
        "bye" => ("waves goodbye", "waving goodbye"),
        "byebye" => ("waves goodbye with both hands", "waving goodbye with both hands"),
        "guide" => (
            "guides someone, showing the way with the arm",
            "showing the way with a gesture",
        ),
        "respond" => ("responds with a gesture", "responding with a gesture"),
        "call" => ("calls someone over with a beckoning gesture", "beckoning someone over"),
        "kick" => ("kicks", "kicking"),
        "punch" => ("punches", "punching"),
        "slash" => ("slashes with a sword", "slashing with a sword"),
        "dance" | "dance-short" | "dance-long" => ("dances", "dancing"),
        "wave-both-hands" => ("waves both hands", "waving both hands"),
        "wave-left-hand" => ("waves the left hand", "waving the left hand"),
        "wave-right-hand" => ("waves the right hand", "waving the right hand"),
        "raise-up-both-hands" => ("raises both hands", "raising both hands"),
        "raise-up-left-hand" => ("raises the left hand", "raising the left hand"),
        "raise-up-right-hand" => ("raises the right hand", "raising the right hand"),
        other => {
            let words = other.replace('-', " ");
            return (format!("performs {words}"), format!("performing {words}"));
        }
    };
    (verb.to_string(), gerund.to_string())
}

fn bandai_style(style: &str) -> &'static str {
    match style {
        "happy" => " happily",
        "sad" => " sadly",
        "angry" => " angrily",
        "proud" => " proudly",
        "not-confident" => " without confidence",
        "masculine" | "masculinity" => " in a masculine way",
        "feminine" => " in a feminine way",
        "children" | "childish" => " like a child",
        "old" | "elderly" => " like an elderly person",
        "tired" | "exhausted" => " in an exhausted way",
        "active" => " energetically",
        "youthful" => " in a youthful way",
        "musical" => " like in a musical",
        "giant" => " like a giant",
        "chimpira" => " like a swaggering thug",
        _ => "",
    }
}

/// Swaps the words left and right (for mirrored copies).
pub(super) fn swap_sides(s: &str) -> String {
    s.replace("left", "\u{1}")
        .replace("right", "left")
        .replace('\u{1}', "right")
}

/// Content and style from a Bandai file name (`dataset-1_walk-turn-left_tired_001.bvh`).
pub fn bandai_labels(file_stem: &str) -> Option<(String, String)> {
    let mut parts = file_stem.split('_');
    let _dataset = parts.next()?;
    let content = parts.next()?.to_string();
    let style = parts.next()?.to_string();
    Some((content, style))
}

/// Several phrasings of a Bandai clip's labels.
pub fn bandai_captions(content: &str, style: &str) -> Vec<String> {
    let (verb, gerund) = bandai_action(content);
    let adv = bandai_style(style);
    vec![
        format!("a person {verb}{adv}"),
        format!("{gerund}{adv}"),
        format!("someone {verb}{adv}"),
    ]
}

pub(super) fn cmu_captions(desc: &str) -> Vec<String> {
    let d = desc.trim().to_lowercase();
    vec![
        d.clone(),
        format!("a person: {d}"),
        format!("motion of someone doing {d}"),
    ]
}

pub(super) fn read_cmu_descriptions(csv: &Path) -> HashMap<String, String> {
    let mut out = HashMap::new();
    let Ok(text) = std::fs::read_to_string(csv) else {
        return out;
    };
    for line in text.lines().skip(1) {
        // "Subject","Trial #","Motion Description",…: split on commas outside quotes.
        let mut fields = Vec::new();
        let (mut cur, mut quoted) = (String::new(), false);
        for c in line.chars() {
            match c {
                '"' => quoted = !quoted,
                ',' if !quoted => fields.push(std::mem::take(&mut cur)),
                c => cur.push(c),
            }
        }
        fields.push(cur);
        if fields.len() >= 3 {
            if let (Ok(s), Ok(t)) = (fields[0].trim().parse::<u32>(), fields[1].trim().parse::<u32>()) {
                out.insert(format!("{s:02}_{t:02}"), fields[2].clone());
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn labels_and_captions() {
        let (c, s) = bandai_labels("dataset-1_walk-turn-left_tired_001").unwrap();
        assert_eq!((c.as_str(), s.as_str()), ("walk-turn-left", "tired"));
        let caps = bandai_captions(&c, &s);
        assert_eq!(caps[0], "a person walks while turning left in an exhausted way");
        assert_eq!(
            swap_sides(&caps[0]),
            "a person walks while turning right in an exhausted way"
        );
        assert!(caps.len() >= 3);
    }

    #[test]
    fn split_is_by_name_and_stable() {
        let names: Vec<String> = (0..1000).map(|i| format!("clip_{i}")).collect();
        let val = names.iter().filter(|n| is_val(n, 0.1)).count();
        assert!((60..140).contains(&val), "{val}");
        // Known values, so a change of hash or threshold shows (FNV-1a's own test vector first).
        assert_eq!(stable_hash("a"), 0xaf63_dc4c_8601_ec8c);
        assert!(is_val("01_01", 0.1)); // 0.0692
        assert!(is_val("clip_7", 0.1)); // 0.0449
        assert!(!is_val("07_01", 0.1)); // 0.2698
        assert!(!is_val("dataset-1_walk_normal_001", 0.1)); // 0.1691
        assert!(is_val("dataset-1_walk_normal_001", 0.2));
    }
}
