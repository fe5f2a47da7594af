//! Golden outputs of generation with the shipped models: the demo (students and the full
//! sampler), every variant, a control scene (path, waypoint, pose key, effector), a loop,
//! region regeneration (whole body and some parts) and the face curves. Each case's
//! output bytes (body and detail features, the motion's rotations, root and expressions,
//! or the face weights) are hashed with SHA-256 and compared with
//! `tests/fixtures/golden.json`, made before the pipeline refactor of #36: a refactor
//! must leave every byte as it was.
//!
//! Generation is deterministic on one machine, but the bits depend on the SIMD paths the
//! CPU takes (`model::fused` picks AVX2 at run time; the matrix products pick FMA and
//! AVX-512). The fixture records the paths that made it: on a CPU that takes the same
//! ones the hashes must match exactly; on another, each case's summary numbers must be
//! within [`REL_TOL`] of the recorded ones (and the test says why it did not compare
//! bytes).
//!
//! `MOCO_GOLDEN_WRITE=1 cargo test --release --test golden` rewrites the fixture (only
//! on purpose: a changed output is a changed product).

use std::path::PathBuf;
use std::sync::atomic::AtomicBool;

use moco::body::BodyPart;
use moco::moco::face::scene_face_curves;
use moco::moco::inpaint::Inpaint;
use moco::moco::sampler::{generate, generate_inpainted, Generated, Models};
use moco::moco::scene::{ConditionKind, Effector, PosePin, Sampler, Scene, SceneCondition, Variant};
use serde_json::{json, Value};

/// Relative tolerance of the summary numbers on a CPU with other SIMD paths.
const REL_TOL: f64 = 1e-3;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn fixture_path() -> PathBuf {
    root().join("tests/fixtures/golden.json")
}

/// The SIMD paths this CPU takes, as the fixture records them.
fn simd_paths() -> String {
    #[cfg(target_arch = "x86_64")]
    {
        let f = [
            ("avx2", std::arch::is_x86_feature_detected!("avx2")),
            ("fma", std::arch::is_x86_feature_detected!("fma")),
            ("avx512f", std::arch::is_x86_feature_detected!("avx512f")),
        ];
        let on: Vec<&str> = f.iter().filter(|(_, on)| *on).map(|(n, _)| *n).collect();
        format!("x86_64+{}", on.join("+"))
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        std::env::consts::ARCH.to_string()
    }
}

/// SHA-256 (FIPS 180-4), so the test needs no crate of its own for it.
fn sha256(data: &[u8]) -> String {
    const K: [u32; 64] = [
        0x428a2f98, 0x71374491, 0xb5c0fbcf, 0xe9b5dba5, 0x3956c25b, 0x59f111f1, 0x923f82a4, 0xab1c5ed5, 0xd807aa98,
        0x12835b01, 0x243185be, 0x550c7dc3, 0x72be5d74, 0x80deb1fe, 0x9bdc06a7, 0xc19bf174, 0xe49b69c1, 0xefbe4786,
        0x0fc19dc6, 0x240ca1cc, 0x2de92c6f, 0x4a7484aa, 0x5cb0a9dc, 0x76f988da, 0x983e5152, 0xa831c66d, 0xb00327c8,
        0xbf597fc7, 0xc6e00bf3, 0xd5a79147, 0x06ca6351, 0x14292967, 0x27b70a85, 0x2e1b2138, 0x4d2c6dfc, 0x53380d13,
        0x650a7354, 0x766a0abb, 0x81c2c92e, 0x92722c85, 0xa2bfe8a1, 0xa81a664b, 0xc24b8b70, 0xc76c51a3, 0xd192e819,
        0xd6990624, 0xf40e3585, 0x106aa070, 0x19a4c116, 0x1e376c08, 0x2748774c, 0x34b0bcb5, 0x391c0cb3, 0x4ed8aa4a,
        0x5b9cca4f, 0x682e6ff3, 0x748f82ee, 0x78a5636f, 0x84c87814, 0x8cc70208, 0x90befffa, 0xa4506ceb, 0xbef9a3f7,
        0xc67178f2,
    ];
    let mut h: [u32; 8] = [
        0x6a09e667, 0xbb67ae85, 0x3c6ef372, 0xa54ff53a, 0x510e527f, 0x9b05688c, 0x1f83d9ab, 0x5be0cd19,
    ];
    let mut msg = data.to_vec();
    msg.push(0x80);
    while msg.len() % 64 != 56 {
        msg.push(0);
    }
    msg.extend_from_slice(&((data.len() as u64) * 8).to_be_bytes());
    for block in msg.chunks_exact(64) {
        let mut w = [0u32; 64];
        for (i, c) in block.chunks_exact(4).enumerate() {
            w[i] = u32::from_be_bytes([c[0], c[1], c[2], c[3]]);
        }
        for i in 16..64 {
            let s0 = w[i - 15].rotate_right(7) ^ w[i - 15].rotate_right(18) ^ (w[i - 15] >> 3);
            let s1 = w[i - 2].rotate_right(17) ^ w[i - 2].rotate_right(19) ^ (w[i - 2] >> 10);
            w[i] = w[i - 16].wrapping_add(s0).wrapping_add(w[i - 7]).wrapping_add(s1);
        }
        let mut v = h;
        for i in 0..64 {
            let s1 = v[4].rotate_right(6) ^ v[4].rotate_right(11) ^ v[4].rotate_right(25);
            let ch = (v[4] & v[5]) ^ (!v[4] & v[6]);
            let t1 = v[7]
                .wrapping_add(s1)
                .wrapping_add(ch)
                .wrapping_add(K[i])
                .wrapping_add(w[i]);
            let s0 = v[0].rotate_right(2) ^ v[0].rotate_right(13) ^ v[0].rotate_right(22);
            let maj = (v[0] & v[1]) ^ (v[0] & v[2]) ^ (v[1] & v[2]);
            let t2 = s0.wrapping_add(maj);
            v = [
                t1.wrapping_add(t2),
                v[0],
                v[1],
                v[2],
                v[3].wrapping_add(t1),
                v[4],
                v[5],
                v[6],
            ];
        }
        for (a, b) in h.iter_mut().zip(v) {
            *a = a.wrapping_add(b);
        }
    }
    h.iter().map(|x| format!("{x:08x}")).collect()
}

/// One case's output: the bytes hashed and a few numbers that summarise them.
struct Output {
    bytes: Vec<u8>,
    summary: Vec<f64>,
}

fn push_f32s(bytes: &mut Vec<u8>, values: impl IntoIterator<Item = f32>) {
    for v in values {
        bytes.extend_from_slice(&v.to_le_bytes());
    }
}

/// Sum and sum of magnitudes of `values` (two summary numbers).
fn sums(values: &[f32]) -> [f64; 2] {
    let s = values.iter().map(|&v| v as f64).sum();
    let a = values.iter().map(|&v| (v as f64).abs()).sum();
    [s, a]
}

fn of_generated(g: &Generated) -> Output {
    let m = &g.motion;
    let mut bytes = Vec::new();
    push_f32s(&mut bytes, g.body.iter().copied());
    push_f32s(&mut bytes, g.details.iter().copied());
    push_f32s(&mut bytes, m.local_rotations.iter().flat_map(|q| q.to_array()));
    push_f32s(&mut bytes, m.root_translation.iter().flat_map(|p| p.to_array()));
    push_f32s(&mut bytes, m.expressions.iter().copied());
    let rot: Vec<f32> = m.local_rotations.iter().flat_map(|q| q.to_array()).collect();
    let last = m.root_translation.last().copied().unwrap_or_default();
    let mut summary = vec![m.frame_count() as f64];
    summary.extend(sums(&g.body));
    summary.extend(sums(&g.details));
    summary.extend(sums(&rot));
    summary.extend(last.to_array().map(|v| v as f64));
    summary.extend(sums(&m.expressions));
    Output { bytes, summary }
}

fn cond(kind: ConditionKind, a: f32, b: f32) -> SceneCondition {
    SceneCondition::new(kind, a, b)
}

/// The demo scene's first `secs` seconds (conditions cut there), with its speech.
fn demo(secs: f32) -> Scene {
    let mut s = Scene::load(&root().join("assets/demo.scene.json")).unwrap();
    s.duration_secs = secs;
    s.conditions.retain(|c| c.start_secs < secs - 0.5);
    for c in &mut s.conditions {
        c.end_secs = c.end_secs.min(secs);
    }
    s
}

/// A walk along a path, with a waypoint, a pose key and a wrist target.
fn control_scene() -> Scene {
    let mut s = Scene::new(4.0);
    s.seed = 5;
    s.conditions = vec![
        SceneCondition::text("a person walks forward", 0.0, 4.0),
        cond(
            ConditionKind::Trajectory {
                points: vec![[0.0, 0.0], [0.0, -1.5], [0.8, -2.5]],
            },
            0.0,
            3.0,
        ),
        cond(
            ConditionKind::Waypoint {
                position: [1.0, -3.0],
                heading_deg: Some(-45.0),
            },
            3.8,
            3.8,
        ),
        cond(
            ConditionKind::Pose {
                rotations: vec![[0.0, 0.0, 0.0, 1.0]; 22],
                root: None,
                positions: vec![],
                file: None,
                frame_idx: 0,
                pin: PosePin::Rotations,
            },
            2.0,
            2.0,
        ),
        cond(
            ConditionKind::Effector {
                joint: Effector::RightWrist,
                position: [0.8, -2.5, 1.3],
            },
            3.0,
            3.2,
        ),
    ];
    s
}

fn run(s: &Scene, m: &Models) -> Generated {
    generate(s, m, &mut |_, _| {}, &AtomicBool::new(false)).unwrap()
}

/// Every case, in order: (name, output).
fn cases(m: &Models) -> Vec<(String, Output)> {
    let mut out = Vec::new();
    let demo_fast = demo(5.0);
    let g = run(&demo_fast, m);
    let face = scene_face_curves(&demo_fast, &g.motion, m.vad.as_ref(), 30.0).unwrap();
    out.push(("demo_fast".to_string(), of_generated(&g)));
    let mut face_bytes = Vec::new();
    push_f32s(&mut face_bytes, face.weights.iter().copied());
    let mut face_summary = vec![face.frame_count() as f64];
    face_summary.extend(sums(&face.weights));
    out.push((
        "face_curves".to_string(),
        Output {
            bytes: face_bytes,
            summary: face_summary,
        },
    ));

    let mut full = demo(4.0);
    full.sampler = Sampler::Full;
    full.steps = 8;
    out.push(("demo_full".to_string(), of_generated(&run(&full, m))));

    for (name, v) in [
        ("text_only", Variant::TextOnly),
        ("audio_only", Variant::AudioOnly),
        ("weighted_average", Variant::WeightedAverage),
        ("combine_last", Variant::CombineLast),
    ] {
        let mut s = demo(4.0);
        s.variant = v;
        out.push((format!("variant_{name}"), of_generated(&run(&s, m))));
    }

    out.push(("control".to_string(), of_generated(&run(&control_scene(), m))));

    let mut looped = Scene::new(3.0);
    looped.seed = 9;
    looped.looped = true;
    looped.conditions = vec![SceneCondition::text("a person walks forward", 0.0, 3.0)];
    out.push(("loop".to_string(), of_generated(&run(&looped, m))));

    let mut base = Scene::new(4.0);
    base.seed = 3;
    base.conditions = vec![
        SceneCondition::text("a person walks forward", 0.0, 2.0),
        SceneCondition::text("a person waves the right hand", 2.0, 4.0),
    ];
    let kept = run(&base, m).motion;
    let cancel = AtomicBool::new(false);
    for (name, parts) in [
        ("region_whole", vec![]),
        ("region_arms", vec![BodyPart::RightArm, BodyPart::Hands]),
    ] {
        let ip = Inpaint::region_secs(kept.clone(), 1.5, 2.5, parts).unwrap();
        let g = generate_inpainted(&base, m, &ip, &mut |_, _| {}, &cancel).unwrap();
        out.push((name.to_string(), of_generated(&g)));
    }
    out
}

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() <= REL_TOL * a.abs().max(b.abs()) + 1e-6
}

#[test]
fn generation_outputs_match_the_golden_hashes() {
    let models = Models::load(&root().join("models"));
    let started = std::time::Instant::now();
    let got = cases(&models);
    eprintln!("{} cases in {:.1} s", got.len(), started.elapsed().as_secs_f64());
    let simd = simd_paths();
    if std::env::var_os("MOCO_GOLDEN_WRITE").is_some() {
        let cases: serde_json::Map<String, Value> = got
            .iter()
            .map(|(name, o)| {
                (
                    name.clone(),
                    json!({ "sha256": sha256(&o.bytes), "summary": o.summary }),
                )
            })
            .collect();
        let doc = json!({ "simd": simd, "cases": cases });
        let text = serde_json::to_string_pretty(&doc).unwrap() + "\n";
        std::fs::write(fixture_path(), text).unwrap();
        eprintln!("wrote {}", fixture_path().display());
        return;
    }
    let doc: Value = serde_json::from_str(&std::fs::read_to_string(fixture_path()).unwrap()).unwrap();
    let recorded_simd = doc["simd"].as_str().unwrap();
    let exact = recorded_simd == simd;
    if !exact {
        eprintln!(
            "this CPU takes SIMD paths {simd}, the hashes were made on {recorded_simd}: \
             comparing summary numbers within {REL_TOL} instead of bytes"
        );
    }
    let mut failures = Vec::new();
    for (name, o) in &got {
        let Some(want) = doc["cases"].get(name) else {
            failures.push(format!("{name}: no recorded case"));
            continue;
        };
        let hash = sha256(&o.bytes);
        let want_summary: Vec<f64> = want["summary"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap())
            .collect();
        if exact {
            if hash != want["sha256"].as_str().unwrap() {
                failures.push(format!(
                    "{name}: sha256 {hash}, recorded {}; summary {:?}, recorded {want_summary:?}",
                    want["sha256"], o.summary
                ));
            }
        } else if o.summary.len() != want_summary.len()
            || o.summary.iter().zip(&want_summary).any(|(a, b)| !close(*a, *b))
        {
            failures.push(format!("{name}: summary {:?}, recorded {want_summary:?}", o.summary));
        }
    }
    let recorded = doc["cases"].as_object().map_or(0, |c| c.len());
    if recorded != got.len() {
        failures.push(format!("{} cases run, {recorded} recorded", got.len()));
    }
    assert!(failures.is_empty(), "outputs changed:\n{}", failures.join("\n"));
}

#[test]
fn sha256_matches_the_standard_vectors() {
    assert_eq!(
        sha256(b""),
        "e3b0c44298fc1c149afbf4c8996fb92427ae41e4649b934ca495991b7852b855"
    );
    assert_eq!(
        sha256(b"abc"),
        "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
    );
    let long = vec![b'a'; 1000];
    assert_eq!(
        sha256(&long),
        "41edece42d63e8d9bf515a9ba6932e1c20cbc9f5a5d134645adb5db1b9737ea3"
    );
}
