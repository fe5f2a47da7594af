//! Audio loading, features and voice activity on real speech (BEAT2 speaker 2).

use std::path::{Path, PathBuf};

use moco::encode::audio::{analyze, load_audio, AudioClip, AudioFeatures};
use moco::encode::vad::{default_weights, SileroVad};
use moco::encode::AUDIO_FEATURE_DIM;

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures").join(name)
}

fn shared(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/data/beat2")
        .join(name)
}

/// Word intervals (start, end, text) of a Praat TextGrid's first tier.
fn textgrid(path: &Path) -> Vec<(f32, f32, String)> {
    let text = std::fs::read_to_string(path).unwrap();
    let mut out = Vec::new();
    let (mut xmin, mut xmax) = (None, None);
    let mut in_words = false;
    for line in text.lines().map(str::trim) {
        if line.starts_with("name = ") {
            in_words = line.contains("\"words\"");
        }
        if !in_words {
            continue;
        }
        if let Some(v) = line.strip_prefix("xmin = ") {
            xmin = v.trim().parse::<f32>().ok();
        } else if let Some(v) = line.strip_prefix("xmax = ") {
            xmax = v.trim().parse::<f32>().ok();
        } else if let Some(v) = line.strip_prefix("text = ") {
            if let (Some(a), Some(b)) = (xmin, xmax) {
                out.push((a, b, v.trim().trim_matches('"').to_string()));
            }
        }
    }
    out
}

fn overlap(segments: &[(f32, f32)], a: f32, b: f32) -> f32 {
    segments.iter().map(|&(s, e)| (e.min(b) - s.max(a)).max(0.0)).sum()
}

#[test]
fn silero_port_matches_the_numpy_reference() {
    let vad = SileroVad::load(&default_weights()).unwrap();
    let clip = load_audio(&fixture("beat2_scott_20s.wav")).unwrap();
    let reference: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(fixture("silero_reference.json")).unwrap()).unwrap();
    let want: Vec<f32> = reference["probabilities"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap() as f32)
        .collect();
    let got = vad.speech_probabilities(&clip.samples).unwrap();
    assert_eq!(got.len(), want.len());
    let worst = got.iter().zip(&want).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
    assert!(worst < 1e-4, "worst difference {worst}");
}

fn check_against_textgrid(clip: &AudioClip, feats: &AudioFeatures, grid: &[(f32, f32, String)], label: &str) {
    let (mut words, mut words_in, mut silence, mut silence_in) = (0.0, 0.0, 0.0, 0.0);
    for (a, b, t) in grid {
        if *b > clip.duration_secs() {
            continue;
        }
        let covered = overlap(&feats.speech_segments, *a, *b);
        if t.is_empty() {
            silence += b - a;
            silence_in += covered;
        } else {
            words += b - a;
            words_in += covered;
        }
    }
    let (word_cov, silence_cov) = (words_in / words, silence_in / silence);
    assert!(
        word_cov >= 0.9,
        "{label}: speech segments cover {word_cov:.3} of the words"
    );
    assert!(
        silence_cov <= 0.1,
        "{label}: speech segments cover {silence_cov:.3} of the silences"
    );
    // Onsets per second in words vs in silences.
    let count = |want_words: bool| -> (usize, f32) {
        let mut n = 0;
        let mut secs = 0.0;
        for (a, b, t) in grid {
            if t.is_empty() == want_words || *b > clip.duration_secs() {
                continue;
            }
            secs += b - a;
            n += feats.onsets_secs.iter().filter(|&&o| o >= *a && o < *b).count();
        }
        (n, secs)
    };
    let ((nw, sw), (ns, ss)) = (count(true), count(false));
    assert!(
        nw as f32 / sw > 1.5 * ns as f32 / ss,
        "{label}: onsets {nw}/{sw:.1}s in words vs {ns}/{ss:.1}s in silence"
    );
}

#[test]
fn beat2_speech_frames_vad_and_onsets_follow_the_transcript() {
    let clip = load_audio(&shared("2_scott_0_1_1.wav")).unwrap();
    let grid = textgrid(&shared("2_scott_0_1_1.TextGrid"));
    let vad = SileroVad::load(&default_weights()).unwrap();
    let feats = analyze(&clip, Some(&vad)).unwrap();
    assert!(feats.silero);
    assert!(
        (feats.frames as f32 - clip.duration_secs() * 20.0).abs() <= 1.0,
        "{} frames for {} s",
        feats.frames,
        clip.duration_secs()
    );
    assert_eq!(feats.features.len(), feats.frames * AUDIO_FEATURE_DIM);
    assert!(feats.features.iter().all(|v| v.is_finite()));
    check_against_textgrid(&clip, &feats, &grid, "silero");
}

#[test]
fn energy_vad_is_a_usable_fallback() {
    let clip = load_audio(&fixture("beat2_scott_20s.wav")).unwrap();
    let grid = textgrid(&shared("2_scott_0_1_1.TextGrid"));
    let feats = analyze(&clip, None).unwrap();
    assert!(!feats.silero && !feats.speech_segments.is_empty());
    let (mut words, mut words_in) = (0.0, 0.0);
    for (a, b, t) in grid.iter().filter(|g| g.1 <= 20.0 && !g.2.is_empty()) {
        let _ = t;
        words += b - a;
        words_in += overlap(&feats.speech_segments, *a, *b);
    }
    assert!(
        words_in / words > 0.8,
        "energy VAD covers {:.2} of the words",
        words_in / words
    );
}

#[test]
fn the_same_speech_as_44k_stereo_wav_or_mp3_gives_the_same_features() {
    let original = load_audio(&fixture("beat2_scott_20s.wav")).unwrap();
    let mut reference = original.clone();
    reference.samples.truncate(4 * 16_000);
    let base = analyze(&reference, None).unwrap();
    for name in ["beat2_scott_4s_44k_stereo.wav", "beat2_scott_4s.mp3"] {
        let clip = load_audio(&fixture(name)).unwrap();
        // MP3 frames add encoder delay and padding (about 50 ms at 44.1 kHz).
        assert!(
            (clip.duration_secs() - 4.0).abs() < 0.06,
            "{name}: {} s",
            clip.duration_secs()
        );
        let f = analyze(&clip, None).unwrap();
        assert!((f.frames as i64 - base.frames as i64).abs() <= 1);
        let n = f.frames.min(base.frames) - 1;
        // Mean absolute difference of the standardised mel/flux/energy features, frames 1..n.
        let mut diff = 0.0f32;
        for k in 1..n {
            for d in 0..42 {
                diff += (f.features[k * AUDIO_FEATURE_DIM + d] - base.features[k * AUDIO_FEATURE_DIM + d]).abs();
            }
        }
        let mean = diff / ((n - 1) * 42) as f32;
        assert!(mean < 0.15, "{name}: mean feature difference {mean}");
        let matched = base
            .onsets_secs
            .iter()
            .filter(|o| f.onsets_secs.iter().any(|p| (*p - **o).abs() < 0.03))
            .count();
        assert!(
            matched as f32 >= 0.8 * base.onsets_secs.len() as f32,
            "{name}: {matched}/{} onsets agree",
            base.onsets_secs.len()
        );
    }
}

fn wav_header(rate: u32, channels: u16, data_bytes: u32) -> Vec<u8> {
    let mut h = Vec::new();
    h.extend(b"RIFF");
    h.extend((36 + data_bytes).to_le_bytes());
    h.extend(b"WAVEfmt ");
    h.extend(16u32.to_le_bytes());
    h.extend(1u16.to_le_bytes());
    h.extend(channels.to_le_bytes());
    h.extend(rate.to_le_bytes());
    h.extend((rate * channels as u32 * 2).to_le_bytes());
    h.extend((channels * 2).to_le_bytes());
    h.extend(16u16.to_le_bytes());
    h.extend(b"data");
    h.extend(data_bytes.to_le_bytes());
    h
}

#[test]
fn bad_audio_gives_clear_errors() {
    let dir = tempfile::tempdir().unwrap();
    let write = |name: &str, bytes: &[u8]| {
        let p = dir.path().join(name);
        std::fs::write(&p, bytes).unwrap();
        p
    };
    let good = std::fs::read(fixture("beat2_scott_20s.wav")).unwrap();
    let mut three_hours = wav_header(16_000, 1, (3 * 3600 * 16_000 * 2) as u32);
    three_hours.extend(&good[44..44 + 32_000]);
    let cases = [
        (write("empty.wav", b""), "not a readable WAV"),
        (write("header.wav", &good[..30]), "not a readable WAV"),
        (
            write("zero_rate.wav", &[wav_header(0, 1, 4), vec![0, 0, 0, 0]].concat()),
            "wav",
        ),
        (write("noise.mp3", &[0x13u8; 4000]), "not a supported audio file"),
        (
            write("text.ogg", b"this is plainly not audio, just some text"),
            "not a supported audio file",
        ),
        (write("three_hours.wav", &three_hours), "minutes of audio per clip"),
        (write("no_samples.wav", &wav_header(16_000, 1, 0)), "no audio samples"),
    ];
    for (path, want) in cases {
        let e = load_audio(&path)
            .err()
            .unwrap_or_else(|| panic!("{} loaded", path.display()))
            .to_string();
        assert!(e.contains(&*path.display().to_string()), "{e}");
        assert!(
            e.to_lowercase().contains(&want.to_lowercase()),
            "{}: `{e}` lacks `{want}`",
            path.display()
        );
    }
}

/// Speech files are decoded once while they stay as they are (#35: a live edit reads
/// them at every edit), and again once the file changes.
#[test]
fn a_kept_audio_file_is_decoded_again_only_when_it_changes() {
    use moco::encode::audio::load_audio_kept;
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("speech.wav");
    let write = |samples: usize, value: i16| {
        let spec = hound::WavSpec {
            channels: 1,
            sample_rate: 16_000,
            bits_per_sample: 16,
            sample_format: hound::SampleFormat::Int,
        };
        let mut w = hound::WavWriter::create(&path, spec).unwrap();
        for _ in 0..samples {
            w.write_sample(value).unwrap();
        }
        w.finalize().unwrap();
    };
    write(16_000, 1000);
    let a = load_audio_kept(&path).unwrap();
    let b = load_audio_kept(&path).unwrap();
    assert!(std::sync::Arc::ptr_eq(&a, &b), "the same file was decoded twice");
    write(24_000, -1000);
    let c = load_audio_kept(&path).unwrap();
    assert_eq!(c.samples.len(), 24_000);
    assert!(c.samples[100] < 0.0, "the changed file's old samples were kept");
    assert!(load_audio_kept(&dir.path().join("missing.wav")).is_err());
}
