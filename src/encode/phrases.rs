//! The phrases a text model knows well: captions from its training data with how many
//! training clips carry them (`models/t2m/phrases.json`, written by `moco dataset build`,
//! carried by `moco train` and `moco pack`).
//! The editor suggests the ones that share words with a prompt, and says quietly when a
//! prompt shares words with few training clips (the model has seen little like it).
//!
//! Word overlap rather than embedding distance: it is instant on the UI thread, needs no
//! model, and names what matched. Words are lower-cased, stripped of "s"/"ing"/"ed"
//! endings and of words that say nothing about motion ("a", "the", "person", …).

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

use serde::{Deserialize, Serialize};

use super::EncodeError;

/// One known phrase.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct Phrase {
    pub text: String,
    /// Training clips captioned with it (mirrored copies not counted).
    pub clips: usize,
    /// Its motion words, found once when the book is made or read (the editor asks for
    /// advice on every frame a text clip is selected).
    #[serde(skip)]
    pub words: BTreeSet<String>,
}

/// The file: its phrases, most frequent first.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct PhraseBook {
    pub version: u32,
    /// What the phrases were taken from.
    pub source: String,
    pub phrases: Vec<Phrase>,
    /// Training clips whose captions hold each word stem.
    #[serde(default)]
    pub clips_per_word: BTreeMap<String, usize>,
    /// Below this many training clips a word counts as rarely seen.
    #[serde(default = "default_few_clips")]
    pub few_clips: usize,
}

fn default_few_clips() -> usize {
    FEW_CLIPS
}

/// What the book says of a prompt.
#[derive(Clone, Debug, PartialEq)]
pub struct PromptAdvice {
    /// Known phrases sharing the most words with the prompt, best first.
    pub suggestions: Vec<String>,
    /// The prompt's rarest motion word as written, with the training clips holding it:
    /// what the model has seen of it (`None` without such words).
    pub rarest_word: Option<(String, usize)>,
    /// The prompt is far from the training text: some motion word of it is in fewer
    /// than [`PhraseBook::few_clips`] training clips.
    pub few_examples: bool,
}

/// The default of [`PhraseBook::few_clips`].
pub const FEW_CLIPS: usize = 5;

const STOP: &[&str] = &[
    "a",
    "an",
    "the",
    "person",
    "someone",
    "somebody",
    "human",
    "man",
    "woman",
    "he",
    "she",
    "his",
    "her",
    "they",
    "their",
    "is",
    "are",
    "and",
    "then",
    "with",
    "of",
    "to",
    "in",
    "on",
    "at",
    "up",
    "down",
    "it",
    "its",
    "by",
    "for",
    "from",
    "as",
    "like",
    "while",
    "way",
    "does",
    "do",
    "doing",
    "performs",
    "perform",
    "motion",
    "something",
    "some",
    "that",
    "this",
    "be",
    "being",
    "very",
    "again",
    "also",
    "over",
    "into",
    "out",
    "off",
    "s",
    "you",
    "your",
    "yours",
    "yourself",
    "my",
    "me",
    "i",
    "we",
    "our",
    "us",
    "them",
    "him",
    "himself",
    "herself",
    "themselves",
    "please",
    "make",
    "makes",
    "let",
    "lets",
];

/// A word's stem: lower case, letters only, common endings dropped.
fn stem(word: &str) -> String {
    let w: String = word
        .chars()
        .filter(|c| c.is_alphabetic())
        .flat_map(char::to_lowercase)
        .collect();
    for suffix in ["ing", "ed", "es", "s"] {
        if let Some(b) = w.strip_suffix(suffix) {
            if b.chars().count() >= 3 {
                let b = b.to_string();
                // "sitting" → "sitt" → "sit"; "jogged" → "jog".
                let bytes = b.as_bytes();
                if bytes.len() >= 2
                    && bytes[bytes.len() - 1] == bytes[bytes.len() - 2]
                    && !b.ends_with("ll")
                    && !b.ends_with("ss")
                {
                    return b[..b.len() - 1].to_string();
                }
                return drop_e(b);
            }
        }
    }
    drop_e(w)
}

/// "dance", "dances", "dancing" and "danced" share one stem.
fn drop_e(w: String) -> String {
    match w.strip_suffix('e') {
        Some(b) if b.chars().count() >= 3 => b.to_string(),
        _ => w,
    }
}

/// The motion words (stems) of a text.
pub fn motion_words(text: &str) -> BTreeSet<String> {
    words_as_written(text).into_keys().collect()
}

/// The motion words of a text by stem, each with the word as the text spells it (the
/// first one, lower case), so a hint can name what the user wrote.
fn words_as_written(text: &str) -> BTreeMap<String, String> {
    let mut out = BTreeMap::new();
    for w in text.split(|c: char| !c.is_alphanumeric()) {
        let lower = w.to_lowercase();
        if w.is_empty() || STOP.contains(&lower.as_str()) {
            continue;
        }
        let s = stem(w);
        if s.len() >= 2 && !STOP.contains(&s.as_str()) {
            out.entry(s).or_insert(lower);
        }
    }
    out
}

impl PhraseBook {
    /// Builds the book from captions, one list per training clip: every caption counts
    /// towards the word counts, those `shown` allows become phrases.
    pub fn from_clips<'a>(
        clips: impl IntoIterator<Item = &'a [String]>,
        source: &str,
        keep: usize,
        shown: &dyn Fn(&str) -> bool,
    ) -> PhraseBook {
        let mut counts: BTreeMap<String, usize> = BTreeMap::new();
        let mut words: BTreeMap<String, usize> = BTreeMap::new();
        for caps in clips {
            let mut seen = BTreeSet::new();
            for c in caps {
                if shown(c) {
                    *counts.entry(c.trim().to_string()).or_default() += 1;
                }
                seen.extend(motion_words(c));
            }
            for w in seen {
                *words.entry(w).or_default() += 1;
            }
        }
        let mut phrases: Vec<Phrase> = counts
            .into_iter()
            .filter(|(t, _)| !t.is_empty())
            .map(|(text, clips)| Phrase {
                words: motion_words(&text),
                text,
                clips,
            })
            .collect();
        // Most frequent first; ties by text, so the file is the same on every run.
        phrases.sort_by(|a, b| b.clips.cmp(&a.clips).then_with(|| a.text.cmp(&b.text)));
        phrases.truncate(keep);
        PhraseBook {
            version: 1,
            source: source.to_string(),
            phrases,
            clips_per_word: words,
            few_clips: FEW_CLIPS,
        }
    }

    /// Reads `path`; a missing or damaged file is an error naming it.
    pub fn load(path: &Path) -> Result<PhraseBook, EncodeError> {
        let bad = |message: String| EncodeError::Model {
            path: path.display().to_string(),
            message,
        };
        let bytes = crate::fsio::read_limited(path, 64 << 20).map_err(|e| bad(e.message))?;
        let mut book: PhraseBook = serde_json::from_slice(&bytes).map_err(|e| {
            bad(format!(
                "line {}: not a phrase book ({e}); `moco dataset build` writes one (shards/phrases.json)",
                e.line()
            ))
        })?;
        if book.version != 1 {
            return Err(bad(format!("version {} (this build reads 1)", book.version)));
        }
        for p in &mut book.phrases {
            p.words = motion_words(&p.text);
        }
        Ok(book)
    }

    /// Suggestions and the few-examples flag for `prompt` (at most `n` suggestions).
    pub fn advise(&self, prompt: &str, n: usize) -> PromptAdvice {
        let written = words_as_written(prompt);
        let words: BTreeSet<String> = written.keys().cloned().collect();
        if words.is_empty() {
            return PromptAdvice {
                suggestions: one_per_meaning(self.phrases.iter(), n),
                rarest_word: None,
                few_examples: false,
            };
        }
        let rarest = written
            .iter()
            .map(|(stem, as_written)| (as_written.clone(), self.clips_per_word.get(stem).copied().unwrap_or(0)))
            .min_by(|a, b| a.1.cmp(&b.1).then_with(|| a.0.cmp(&b.0)));
        let mut scored: Vec<(usize, usize, &Phrase)> = self
            .phrases
            .iter()
            .filter(|p| p.text.trim() != prompt.trim())
            .map(|p| {
                let shared = words.intersection(&p.words).count();
                // Extra words the user did not ask for count against a phrase.
                let extra = p.words.len().saturating_sub(shared);
                (shared, extra, p)
            })
            .filter(|(shared, _, _)| *shared > 0)
            .collect();
        scored.sort_by(|a, b| b.0.cmp(&a.0).then(a.1.cmp(&b.1)).then(b.2.clips.cmp(&a.2.clips)));
        let suggestions = one_per_meaning(scored.into_iter().map(|(_, _, p)| p), n);
        PromptAdvice {
            few_examples: rarest.as_ref().is_some_and(|(_, c)| *c < self.few_clips),
            rarest_word: rarest,
            suggestions,
        }
    }
}

/// The first `n` phrases with distinct motion words: "a person sits", "someone sits" and
/// "sitting" mean one thing, and only the first of them is kept.
fn one_per_meaning<'a>(phrases: impl Iterator<Item = &'a Phrase>, n: usize) -> Vec<String> {
    let mut meanings: Vec<&BTreeSet<String>> = Vec::new();
    let mut out = Vec::new();
    for p in phrases {
        if out.len() >= n {
            break;
        }
        if !meanings.contains(&&p.words) {
            meanings.push(&p.words);
            out.push(p.text.clone());
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn book() -> PhraseBook {
        let clips: Vec<Vec<String>> = vec![
            vec!["a person sits down".into(), "sitting down".into()],
            vec!["a person sits down".into()],
            vec!["a person walks forward".into()],
            vec!["a person walks forward".into()],
            vec!["a person walks forward".into()],
            vec!["a person walks forward happily".into()],
            vec!["a person jumps".into()],
        ];
        let mut b = PhraseBook::from_clips(clips.iter().map(|c| c.as_slice()), "test", 100, &|c| {
            c != "sitting down"
        });
        b.few_clips = 2;
        b
    }

    #[test]
    fn words_are_stemmed_and_stop_words_dropped() {
        let w = motion_words("A person is sitting down on the chair, then walks");
        assert_eq!(w.into_iter().collect::<Vec<_>>(), ["chair", "sit", "walk"]);
        assert_eq!(stem("jumped"), "jump");
        assert_eq!(stem("jogging"), "jog");
        assert_eq!(stem("dances"), stem("dancing"));
    }

    #[test]
    fn suggestions_share_words_and_unknown_words_are_flagged() {
        let b = book();
        assert_eq!(b.phrases[0].text, "a person walks forward");
        assert!(!b.phrases.iter().any(|p| p.text == "sitting down"));
        let a = b.advise("sit on a Chairs", 3);
        assert_eq!(a.suggestions[0], "a person sits down");
        assert!(a.few_examples, "{a:?}"); // "chair" is in no caption
        assert_eq!(a.rarest_word, Some(("chairs".into(), 0)));
        let a = b.advise("walk forward", 3);
        assert!(!a.few_examples && a.suggestions[0].starts_with("a person walks forward"));
        // Emoji only, or nothing: the most frequent phrases, no flag.
        let a = b.advise("🙂🙂", 2);
        assert_eq!(a.suggestions.len(), 2);
        assert!(!a.few_examples);
        let long = "walk ".repeat(2000);
        assert!(!b.advise(&long, 3).few_examples);
    }
}
