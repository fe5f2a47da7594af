//! Crops batched into forward passes, checked through the plan and the sampler.

use std::path::Path;
use std::sync::atomic::AtomicBool;

use rand::SeedableRng;
use rand_distr::{Distribution, StandardNormal};

use super::super::plan::plan;
use super::super::prepare::prepare;
use super::super::sampler::{generate, Models};
use super::super::scene::{CfgWeights, Scene};
use super::*;

/// Every denoiser of a plan (the scene uses all four) with its crops and output width.
fn denoiser_jobs<'a>(
    plan: &'a super::super::plan::Plan<'a>,
    models: &'a Models,
) -> [(&'static str, &'a Checkpoint, &'a Vec<Crop>, usize); 4] {
    use crate::motion::features::{BODY_DIM, DETAIL_DIM};
    [
        ("t2m", models.t2m.get().unwrap(), &plan.t2m_crops, BODY_DIM),
        ("s2g", plan.s2g.unwrap(), &plan.s2g_crops, BODY_DIM),
        ("s2d", plan.s2d.unwrap(), &plan.detail_crops, DETAIL_DIM),
        ("t2v", plan.t2v.unwrap(), &plan.t2v_crops, 3),
    ]
}

fn shipped_models() -> Models {
    Models::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("models"))
}

/// The 16 s, four-clip scene of docs/scenes (text, path, speech, text) at 10 steps.
fn three_tracks(cfg: CfgWeights, speech_cfg: Option<f32>) -> Scene {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("docs/scenes/three_tracks.scene.json");
    let mut s = Scene::load(&p).unwrap();
    s.steps = 10;
    s.cfg = cfg;
    s.conditions[2].cfg = speech_cfg;
    s
}

fn randn(n: usize, seed: u64) -> Vec<f32> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    (0..n).map(|_| StandardNormal.sample(&mut rng)).collect()
}

/// Every denoiser of a scene whose crops mix guidance 1 (text, details, one speech
/// clip's own weight) and 2.5 (path, the other speech): the batch without the
/// unconditional rows of weight 1 gives every crop the same bits as the batch with
/// them, each weight-1 crop exactly its conditional row; the old combine
/// u + 1·(c − u) is that up to rounding.
#[test]
fn crops_of_guidance_one_skip_their_unconditional_row_and_keep_their_bits() {
    let models = shipped_models();
    let cfg = CfgWeights {
        text: 1.0,
        audio: 2.5,
        trajectory: 2.5,
        details: 1.0,
    };
    let scene = three_tracks(cfg, Some(1.0));
    let frames = scene.frames();
    let prep = prepare(&scene, &models, frames).unwrap();
    let plan = plan(&scene, &models, &prep, frames, None).unwrap();
    let jobs = denoiser_jobs(&plan, &models);
    let mut skipped_rows = 0;
    let mut worst_old = 0f32;
    for (name, ck, crops, dim) in jobs {
        let crops: Vec<&Crop> = crops.iter().collect();
        let unit = crops
            .iter()
            .filter(|c| c.cfg == 1.0 && !matches!(c.cond, CropCond::None))
            .count();
        let fast = CropBatch::new(ck, &crops, dim).unwrap();
        let reference = CropBatch::with_options(ck, &crops, dim, true, MAX_CROPS_PER_FORWARD).unwrap();
        assert_eq!(fast.rows() + unit, reference.rows(), "{name}");
        skipped_rows += unit;
        let x = randn(frames * dim, 7);
        for ts in [90u32, 40, 0] {
            let a = fast.predict(&x, ts).unwrap();
            let b = reference.predict(&x, ts).unwrap();
            assert_eq!(a.len(), crops.len());
            for (k, (pa, pb)) in a.iter().zip(&b).enumerate() {
                let same = pa.len() == pb.len() && pa.iter().zip(pb).all(|(u, v)| u.to_bits() == v.to_bits());
                assert!(same, "{name} crop {k} (cfg {}) at t={ts}: bits differ", crops[k].cfg);
            }
            // The old combine at weight 1, from the reference's two rows.
            assert_eq!(reference.passes(), 1, "{name}");
            let chunk = &reference.chunks[0];
            let rows = reference.forward(chunk, &x, ts).unwrap();
            for (k, c) in chunk.combine.iter().enumerate() {
                let Combine::Paired(row) = *c else { continue };
                let len = crops[k].b - crops[k].a;
                let pair = rows.narrow(0, row, 2).unwrap().narrow(1, 0, len).unwrap();
                let old = guided(&pair, 1.0)
                    .unwrap()
                    .flatten_all()
                    .unwrap()
                    .to_vec1::<f32>()
                    .unwrap();
                let d = old.iter().zip(&a[k]).map(|(u, v)| (u - v).abs()).fold(0f32, f32::max);
                worst_old = worst_old.max(d);
            }
        }
    }
    assert!(skipped_rows >= 3, "only {skipped_rows} rows skipped");
    // Rounding of u + (c − u) only (|x̂0| of a few units: a few ulps).
    assert!(
        worst_old > 0.0 && worst_old < 1e-5,
        "old combine differs by {worst_old}"
    );
    eprintln!("rows skipped: {skipped_rows}; old combine u + (c − u) vs c: max |Δ| {worst_old:e}");
}

/// Crops split over several forward passes (as a long scene's are) get what they get
/// in one pass up to the kernels' rounding (their reductions differ by batch size,
/// which is why a scene of up to `MAX_CROPS_PER_FORWARD` crops keeps its one pass),
/// and the same bits on every run, for every denoiser of a scene with text, a path,
/// speech and guided and unguided crops; and the assembly, fed crop by crop, gives
/// the old all-at-once Σ w·x̂ / Σ w bit for bit.
#[test]
fn crops_split_over_forward_passes_match_one_pass_and_repeat_their_bits() {
    let models = shipped_models();
    let scene = three_tracks(CfgWeights::default(), None);
    let frames = scene.frames();
    let prep = prepare(&scene, &models, frames).unwrap();
    let plan = plan(&scene, &models, &prep, frames, None).unwrap();
    let jobs = denoiser_jobs(&plan, &models);
    let bits = |v: &[Vec<f32>]| v.iter().flatten().map(|x| x.to_bits()).collect::<Vec<_>>();
    let mut worst = 0f32;
    for (name, ck, crops, dim) in jobs {
        let crops: Vec<&Crop> = crops.iter().collect();
        let one = CropBatch::with_options(ck, &crops, dim, false, MAX_CROPS_PER_FORWARD).unwrap();
        assert_eq!(one.passes(), 1, "{name}");
        let x = randn(frames * dim, 3);
        for per_pass in [1, 2] {
            let split = CropBatch::with_options(ck, &crops, dim, false, per_pass).unwrap();
            assert_eq!(split.passes(), crops.len().div_ceil(per_pass), "{name}");
            assert_eq!(split.rows(), one.rows(), "{name}");
            for ts in [90u32, 10] {
                let (a, b) = (one.predict(&x, ts).unwrap(), split.predict(&x, ts).unwrap());
                assert_eq!(a.len(), crops.len());
                assert_eq!(b.len(), crops.len());
                assert_eq!(
                    bits(&b),
                    bits(&split.predict(&x, ts).unwrap()),
                    "{name}: not repeatable"
                );
                for (k, (pa, pb)) in a.iter().zip(&b).enumerate() {
                    assert_eq!(pa.len(), pb.len(), "{name} crop {k}");
                    let d = pa.iter().zip(pb).map(|(u, v)| (u - v).abs()).fold(0f32, f32::max);
                    assert!(d < 1e-3, "{name} crop {k}, {per_pass} per pass, t={ts}: differs by {d}");
                    worst = worst.max(d);
                }
            }
        }
    }
    eprintln!("split passes vs one pass: max |Δ| {worst:e}");
    // The assembly against the old one (all predictions at once).
    let crops: Vec<&Crop> = plan.t2m_crops.iter().chain(&plan.s2g_crops).collect();
    let dim = crate::motion::features::BODY_DIM;
    let part_dims: Vec<Vec<usize>> = super::super::timeline::BODY_PARTS
        .iter()
        .map(|&p| crate::motion::features::body_part_dims(p))
        .collect();
    let preds: Vec<Vec<f32>> = crops
        .iter()
        .enumerate()
        .map(|(k, c)| randn((c.b - c.a) * dim, 100 + k as u64))
        .collect();
    let mut num = vec![0.0f32; frames * dim];
    let mut den = vec![0.0f32; frames * dim];
    for (c, p) in crops.iter().zip(&preds) {
        for (k, f) in (c.a..c.b).enumerate() {
            for (pi, dims) in part_dims.iter().enumerate() {
                let w = c.weights[k][pi];
                if w == 0.0 {
                    continue;
                }
                for &d in dims {
                    num[f * dim + d] += w * p[k * dim + d];
                    den[f * dim + d] += w;
                }
            }
        }
    }
    let old: Vec<f32> = num
        .iter()
        .zip(&den)
        .map(|(n, d)| if d.abs() > 1e-6 { n / d } else { 0.0 })
        .collect();
    let mut assembly = Assembly::new(frames, dim, &part_dims);
    for (c, p) in crops.iter().zip(&preds) {
        assembly.add(c, p);
    }
    let new = assembly.finish();
    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    assert_eq!(bits(&new), bits(&old));
}

/// A whole scene at guidance 1 everywhere gives the same bytes with and without the
/// unconditional rows (their conditional rows used).
#[test]
fn a_guidance_one_scene_gives_the_same_bytes_without_its_unconditional_rows() {
    let models = shipped_models();
    let cfg = CfgWeights {
        text: 1.0,
        audio: 1.0,
        trajectory: 1.0,
        details: 1.0,
    };
    let scene = three_tracks(cfg, None);
    let cancel = AtomicBool::new(false);
    let fast = generate(&scene, &models, &mut |_, _| {}, &cancel).unwrap();
    UNIT_GUIDANCE_ROWS.set(true);
    let reference = generate(&scene, &models, &mut |_, _| {}, &cancel);
    UNIT_GUIDANCE_ROWS.set(false);
    let reference = reference.unwrap();
    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    assert!(!fast.details.is_empty());
    assert_eq!(bits(&fast.body), bits(&reference.body));
    assert_eq!(bits(&fast.details), bits(&reference.details));
    // And the rows matter: at weight 2.5 the take is another.
    let guided = generate(
        &three_tracks(CfgWeights::default(), None),
        &models,
        &mut |_, _| {},
        &cancel,
    )
    .unwrap();
    assert_ne!(bits(&fast.body), bits(&guided.body));
}
