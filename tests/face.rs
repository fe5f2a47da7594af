//! The default human's face: the shipped ARKit face shapes (assets/face), what they
//! move, and what a damaged face file does (the body still loads, without a face).

use std::path::Path;

use glam::Vec3;
use moco::body::character::Character;
use moco::body::face::{default_face_path, FaceShapes, FACE_SHAPE_NAMES};
use moco::body::skeleton::joint;

fn human() -> Character {
    Character::default_human(Path::new("assets")).expect("assets/anny is installed by scripts/setup")
}

#[test]
fn shipped_face_shapes_load_and_match_the_generator() {
    let c = human();
    assert!(c.face_error.is_none(), "{:?}", c.face_error);
    let face = c.face.as_ref().unwrap();
    assert_eq!(face.names(), FACE_SHAPE_NAMES.to_vec());
    assert_eq!(face.vertex_count, c.vertex_count());
    // The shipped file is what `moco assets face` makes from the mesh now.
    let (generated, marks) = Character::generate_default_face(Path::new("assets")).unwrap();
    assert_eq!(&generated, face, "assets/face is stale: run `moco assets face`");
    // Landmarks where a face has them: the mouth below the eyes, in front of the head.
    assert!(marks.mouth_centre.z < marks.eyes[0].0.z - 0.04);
    assert!(marks.eyes[0].0.x > 0.02 && marks.eyes[1].0.x < -0.02, "left eye on +X");
    assert!(
        (0.003..0.012).contains(&marks.eye_opening_m[0]),
        "{:?}",
        marks.eye_opening_m
    );
    for s in &face.shapes {
        assert!(s.deltas.len() > 50, "{} moves {} vertices", s.name, s.deltas.len());
    }
}

#[test]
fn shapes_deform_only_the_face() {
    let c = human();
    let face = c.face.as_ref().unwrap();
    let head = c.rest_joint_positions[joint::HEAD];
    let neck = c.rest_joint_positions[joint::NECK];
    for s in &face.shapes {
        for &(v, d) in &s.deltas {
            let p = c.positions[v as usize];
            // On the head and the throat above the neck joint, in front of the ears.
            assert!(
                (p - head).length() < 0.16 && p.z > neck.z - 0.05 && p.y < head.y + 0.03,
                "{} moves vertex {v} at {p} (head {head})",
                s.name
            );
            let on_head: f32 = (0..4)
                .filter(|&i| [joint::HEAD, moco::body::skeleton::JAW].contains(&(c.joints[v as usize][i] as usize)))
                .map(|i| c.weights[v as usize][i])
                .sum();
            // Under the chin the jaw's skin blends into the neck's.
            assert!(
                d.length() <= 0.045 * on_head + 1e-6,
                "{} moves vertex {v} by {d} with {on_head} on the head",
                s.name
            );
        }
    }
    // Region by region: the jaw lowers the chin, blinks move their own eye only, a
    // smile lifts its own corner.
    let name = |n: &str| face.index_of(n).unwrap();
    let moved = |k: usize| -> Vec<(Vec3, Vec3)> {
        face.shapes[k]
            .deltas
            .iter()
            .map(|&(v, d)| (c.positions[v as usize], d))
            .collect()
    };
    let jaw = moved(name("jawOpen"));
    let lowest = jaw.iter().map(|(_, d)| d.z).fold(0.0f32, f32::min);
    assert!(lowest < -0.02, "jawOpen lowers the chin 2+ cm ({lowest})");
    for (p, d) in moved(name("eyeBlinkLeft")) {
        assert!(p.x > 0.0, "left blink moves the right side at {p}");
        assert!(p.z > head.z - 0.02, "left blink below the eye at {p}");
        assert!(d.length() < 0.012);
    }
    for (p, _) in moved(name("eyeBlinkRight")) {
        assert!(p.x < 0.0, "right blink moves the left side at {p}");
    }
    let smile = moved(name("mouthSmileLeft"));
    let lift: f32 = smile.iter().filter(|(p, _)| p.x > 0.0).map(|(_, d)| d.z).sum();
    let other: f32 = smile.iter().filter(|(p, _)| p.x < 0.0).map(|(_, d)| d.z).sum();
    assert!(
        lift > 10.0 * other.abs().max(1e-6),
        "smile left lifts the left corner: {lift} vs {other}"
    );
    // Blending: zero weights leave the rest mesh, weight 1 adds the offsets.
    assert_eq!(c.rest_positions_morphed(&[], &[0.0; 10]), c.positions);
    let open = c.rest_positions_morphed(&[], &[1.0]);
    let (v, d) = face.shapes[0].deltas[0];
    assert!((open[v as usize] - (c.positions[v as usize] + d)).length() < 1e-6);
}

#[test]
fn a_damaged_face_file_leaves_the_body_without_a_face() {
    let good = std::fs::read(default_face_path(Path::new("assets"))).unwrap();
    let dir = tempfile::tempdir().unwrap();
    std::os::unix::fs::symlink(std::fs::canonicalize("assets/anny").unwrap(), dir.path().join("anny")).unwrap();
    std::fs::create_dir_all(dir.path().join("face")).unwrap();
    let path = default_face_path(dir.path());
    // Missing.
    let c = Character::default_human(dir.path()).unwrap();
    assert!(c.face.is_none());
    let e = c.face_error.unwrap();
    assert!(
        e.contains("default_human_face.bin") && e.contains("moco assets face"),
        "{e}"
    );
    // Truncated.
    std::fs::write(&path, &good[..good.len() / 2]).unwrap();
    let c = Character::default_human(dir.path()).unwrap();
    assert!(c.face.is_none() && c.vertex_count() > 10_000);
    let e = c.face_error.unwrap();
    assert!(e.contains("truncated") && e.contains("without face shapes"), "{e}");
    // Made for another mesh.
    let mut other = FaceShapes::from_bytes(&good, human().vertex_count(), &path).unwrap();
    other.vertex_count -= 1;
    std::fs::write(&path, other.to_bytes()).unwrap();
    let e = Character::default_human(dir.path()).unwrap().face_error.unwrap();
    assert!(e.contains("14676 vertices") && e.contains("the mesh changed"), "{e}");
}

// ---------------------------------------------------------------------------------------
// The mapping from a take and its speech to the face weights, on real BEAT2 speech.

mod mapping {
    use std::path::Path;

    use moco::body::face::shape;
    use moco::body::Skeleton;
    use moco::encode::audio::{analyze, load_audio};
    use moco::encode::face::{face_curves, FaceAudio};
    use moco::encode::vad::{default_weights, SileroVad};
    use moco::motion::Motion;

    pub fn pearson(a: &[f32], b: &[f32]) -> f32 {
        let n = a.len().min(b.len()) as f32;
        let (ma, mb) = (a.iter().sum::<f32>() / n, b.iter().sum::<f32>() / n);
        let (mut sab, mut saa, mut sbb) = (0.0, 0.0, 0.0);
        for (x, y) in a.iter().zip(b) {
            sab += (x - ma) * (y - mb);
            saa += (x - ma) * (x - ma);
            sbb += (y - mb) * (y - mb);
        }
        sab / (saa * sbb).sqrt().max(1e-12)
    }

    /// Whether 20 fps frame `k` lies outside every speech segment.
    pub fn in_pause(segments: &[(f32, f32)], k: usize) -> bool {
        let t = (k as f32 + 0.5) / 20.0;
        !segments.iter().any(|&(a, b)| t >= a && t < b)
    }

    #[test]
    fn mouth_opens_with_the_energy_and_closes_in_vad_silence_on_beat2() {
        let clip = load_audio(Path::new("assets/speech/beat2_scott_0_2_2_10s.wav")).unwrap();
        let vad = SileroVad::load(&default_weights()).unwrap();
        let f = analyze(&clip, Some(&vad)).unwrap();
        let audio = FaceAudio::from_features(&f);
        let m = Motion::rest(20.0, f.frames, &Skeleton::rest());
        let c = face_curves(&m, Some(&audio), 3, 20.0);
        assert_eq!(c.frame_count(), f.frames);
        let jaw = c.curve(shape::JAW_OPEN);
        let envelope: Vec<f32> = f.energy_db.iter().map(|d| 10f32.powf(d / 20.0)).collect();
        let r = pearson(&jaw, &envelope);
        assert!(r >= 0.5, "jawOpen vs energy envelope r = {r}");
        // VAD silence: frames outside the VAD's speech segments (pauses of 100 ms or more).
        let silent: Vec<f32> = (0..f.frames)
            .filter(|&k| in_pause(&f.speech_segments, k))
            .map(|k| jaw[k])
            .collect();
        assert!(silent.len() >= 10, "the excerpt has pauses ({} frames)", silent.len());
        let mean_silent = silent.iter().sum::<f32>() / silent.len() as f32;
        eprintln!(
            "BEAT2 excerpt: r = {r:.3}, mean jawOpen in VAD silence {mean_silent:.4} ({} frames)",
            silent.len()
        );
        assert!(mean_silent < 0.05, "jawOpen in VAD silence {mean_silent}");
        let peak = jaw.iter().copied().fold(0.0f32, f32::max);
        assert!((0.4..=0.8).contains(&peak), "jawOpen peak {peak}");
        // Mouth shapes vary with the vowels, only while speaking.
        for s in [shape::MOUTH_FUNNEL, shape::MOUTH_SMILE_LEFT, shape::MOUTH_PUCKER] {
            let w = c.curve(s);
            let max = w.iter().copied().fold(0.0f32, f32::max);
            assert!(max > 0.05, "shape {s} never moves ({max})");
            let in_silence = (0..f.frames)
                .filter(|&k| in_pause(&f.speech_segments, k))
                .map(|k| w[k])
                .fold(0.0f32, f32::max);
            assert!(in_silence < 0.1, "shape {s} in silence {in_silence}");
        }
        // The generated jaw adds to the opening while speaking, not in silence.
        let mut opened = m.clone();
        for t in 0..opened.frame_count() {
            opened.local_rotations[t * 55 + moco::body::skeleton::JAW] =
                glam::Quat::from_rotation_x(if t % 10 < 3 { 0.08 } else { 0.0 });
        }
        let c2 = face_curves(&opened, Some(&audio), 3, 20.0);
        let more: f32 = c2.curve(shape::JAW_OPEN).iter().sum::<f32>() - jaw.iter().sum::<f32>();
        assert!(more > 0.5, "{more}");
        // Deterministic.
        assert_eq!(face_curves(&m, Some(&audio), 3, 20.0), c);
    }
}

// ---------------------------------------------------------------------------------------
// Held-out voices (espeak-ng, never in any training data) through the whole pipeline:
// MOCO generates the take, the face curves come from it and the speech.

#[test]
fn held_out_voices_open_the_mouth_with_the_energy_and_close_it_in_pauses() {
    use moco::body::face::shape;
    use moco::encode::audio::{analyze, load_audio};
    use moco::encode::vad::{default_weights, SileroVad};
    use moco::moco::scene::{Scene, SceneCondition};

    let models = moco::moco::sampler::Models::load(Path::new("models"));
    let vad = SileroVad::load(&default_weights()).unwrap();
    let never = std::sync::atomic::AtomicBool::new(false);
    for name in [
        "espeak_en_us_150wpm.wav",
        "espeak_en_gb_f3_122wpm.wav",
        "espeak_en_scotland_m3_165wpm.wav",
    ] {
        let path = std::fs::canonicalize(Path::new("tests/fixtures").join(name)).unwrap();
        let clip = load_audio(&path).unwrap();
        let secs = clip.duration_secs();
        assert!((10.0..=12.0).contains(&secs), "{name}: {secs} s");
        let mut scene = Scene::new(secs);
        scene.seed = 11;
        scene.steps = 20;
        scene.conditions = vec![
            SceneCondition::text("a person stands and talks", 0.0, secs),
            SceneCondition::speech(&path, 0.0, 0.0, secs),
        ];
        let g = moco::moco::sampler::generate(&scene, &models, &mut |_, _| {}, &never).unwrap();
        let c = moco::moco::face::scene_face_curves(&scene, &g.motion, Some(&vad), 20.0).unwrap();
        let f = analyze(&clip, Some(&vad)).unwrap();
        let n = c.frame_count().min(f.frames);
        let jaw = &c.curve(shape::JAW_OPEN)[..n];
        let envelope: Vec<f32> = f.energy_db[..n].iter().map(|d| 10f32.powf(d / 20.0)).collect();
        let r = mapping::pearson(jaw, &envelope);
        let pauses: Vec<f32> = (0..n)
            .filter(|&k| mapping::in_pause(&f.speech_segments, k))
            .map(|k| jaw[k])
            .collect();
        let pause_mean = pauses.iter().sum::<f32>() / pauses.len().max(1) as f32;
        let speech_mean = (0..n)
            .filter(|&k| !mapping::in_pause(&f.speech_segments, k))
            .map(|k| jaw[k])
            .sum::<f32>()
            / (n - pauses.len()).max(1) as f32;
        eprintln!(
            "FACE_VOICE {{\"voice\": \"{name}\", \"secs\": {secs:.2}, \"r_jawopen_energy\": {r:.3}, \"mean_jawopen_in_vad_pauses\": {pause_mean:.4}, \"pause_frames\": {}, \"mean_jawopen_in_speech\": {speech_mean:.3}}}",
            pauses.len()
        );
        assert!(r >= 0.5, "{name}: r = {r}");
        assert!(pauses.len() >= 10, "{name}: {} pause frames", pauses.len());
        assert!(pause_mean < 0.05, "{name}: {pause_mean} in pauses");
        assert!(
            speech_mean > 5.0 * pause_mean.max(0.01),
            "{name}: {speech_mean} while speaking"
        );
    }
}
