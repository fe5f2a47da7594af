//! The default human: the CC0 MakeHuman mesh (assets/anny, installed by scripts/setup)
//! posed onto our rest skeleton, its skin weights, and CPU skinning of a real walk.

// Joint-index loops read closer to the maths (as in the library).
#![allow(clippy::needless_range_loop)]

use std::path::Path;

use glam::{Quat, Vec3};
use moco::body::character::{world_from_joint, Character, CharacterError, Surface};
use moco::body::fk::fk_frame;
use moco::body::skeleton::joint_index;
use moco::body::{Skeleton, JOINT_COUNT};
use moco::motion::retarget::load_bvh_motion;

fn human() -> Character {
    Character::default_human(Path::new("assets")).expect("assets/anny is installed by scripts/setup")
}

fn j(name: &str) -> usize {
    joint_index(name).unwrap()
}

/// Vertices whose largest weight is on one of `joints`.
fn vertices_on(c: &Character, joints: &[usize]) -> Vec<Vec3> {
    (0..c.vertex_count())
        .filter(|&v| joints.contains(&(c.joints[v][0] as usize)))
        .map(|v| c.positions[v])
        .collect()
}

fn bbox(points: &[Vec3]) -> (Vec3, Vec3) {
    moco::body::character::bounds(points)
}

#[test]
fn default_human_sits_on_the_rest_skeleton() {
    let c = human();
    let rest = Skeleton::rest().rest_positions();
    assert_eq!(c.rest_joint_positions, rest);
    assert_eq!(c.skeleton, Skeleton::rest());
    assert!(c.vertex_count() > 10_000, "{} vertices", c.vertex_count());
    assert_eq!(c.indices.len() % 3, 0);
    assert!(c.indices.iter().all(|&i| (i as usize) < c.vertex_count()));
    assert_eq!(c.normals.len(), c.vertex_count());
    assert_eq!(c.uvs.as_ref().map(|u| u.len()), Some(c.vertex_count()));
    // Body skin plus two eyeballs, covering every triangle.
    let surfaces: Vec<Surface> = c.submeshes.iter().map(|s| s.surface).collect();
    assert_eq!(surfaces, [Surface::Skin, Surface::Eye, Surface::Eye]);
    assert_eq!(
        c.submeshes.iter().map(|s| s.index_count as usize).sum::<usize>(),
        c.indices.len()
    );

    // The wrist joint lies inside the hand (wrist + fingers) vertices' box, the elbow
    // inside the forearm's, the head joint inside the head's.
    for side in ["left", "right"] {
        let hand: Vec<usize> = std::iter::once(j(&format!("{side}_wrist")))
            .chain(moco::body::skeleton::FINGER_JOINTS.filter(|&f| moco::body::JOINT_NAMES[f].starts_with(side)))
            .collect();
        let (lo, hi) = bbox(&vertices_on(&c, &hand));
        let wrist = rest[j(&format!("{side}_wrist"))];
        assert!(
            wrist.cmpgt(lo).all() && wrist.cmplt(hi).all(),
            "{side} wrist {wrist} outside {lo}..{hi}"
        );
        // The hand is flat, palm down: much wider along the arm than it is thick.
        assert!(hi.z - lo.z < 0.09 && hi.x - lo.x > 0.15, "{side} hand box {lo}..{hi}");
        let (lo, hi) = bbox(&vertices_on(&c, &[j(&format!("{side}_elbow"))]));
        let elbow = rest[j(&format!("{side}_elbow"))];
        assert!(
            elbow.cmpgt(lo - 0.02).all() && elbow.cmplt(hi + 0.02).all(),
            "{side} elbow {elbow} vs {lo}..{hi}"
        );
        // T-pose: the forearm is horizontal, centred on the joints' height.
        assert!(
            ((lo.z + hi.z) / 2.0 - elbow.z).abs() < 0.03,
            "{side} forearm centre {lo}..{hi}"
        );
    }
    let (lo, hi) = bbox(&vertices_on(&c, &[j("head")]));
    assert!(rest[j("head")].cmpgt(lo).all() && rest[j("head")].cmplt(hi).all());

    // Feet: the lowest vertices, on the floor under the skeleton's standing height.
    let (all_lo, all_hi) = c.rest_bounds();
    let floor = -Skeleton::rest().rest_pelvis_height();
    assert!(
        (all_lo.z - floor).abs() < 0.01,
        "mesh bottom {} vs floor {floor}",
        all_lo.z
    );
    for side in ["left", "right"] {
        let (lo, _) = bbox(&vertices_on(
            &c,
            &[j(&format!("{side}_ankle")), j(&format!("{side}_foot"))],
        ));
        assert!((lo.z - all_lo.z).abs() < 0.005, "{side} foot bottom {}", lo.z);
    }
    // Human height and arm span (T-pose).
    let height = all_hi.z - all_lo.z;
    assert!((1.6..1.75).contains(&height), "height {height}");
    assert!(
        (1.55..1.8).contains(&(all_hi.x - all_lo.x)),
        "arm span {}",
        all_hi.x - all_lo.x
    );
}

#[test]
fn weights_are_normalised_and_left_right_symmetric() {
    let c = human();
    for v in 0..c.vertex_count() {
        let sum: f32 = c.weights[v].iter().sum();
        assert!((sum - 1.0).abs() < 1e-5, "vertex {v}: weights sum {sum}");
        assert!(c.weights[v][0] > 0.0, "vertex {v} has no weight");
        assert!(c.weights[v].windows(2).all(|w| w[0] >= w[1]));
        assert!(c.joints[v].iter().all(|&jj| (jj as usize) < JOINT_COUNT));
    }
    // The jaw carries the lower face; the eyeballs sit rigidly in the head, in front of
    // the eye joints.
    let on_jaw = (0..c.vertex_count())
        .filter(|&v| c.joints[v][0] as usize == j("jaw"))
        .count();
    assert!(on_jaw > 100, "{on_jaw} vertices mainly on the jaw");
    let eye = &c.submeshes[1];
    let v0 = c.indices[eye.first_index as usize] as usize;
    assert_eq!((c.joints[v0][0] as usize, c.weights[v0][0]), (j("head"), 1.0));
    let eye_joint = c.rest_joint_positions[j("left_eye")];
    let d = c.positions[v0] - eye_joint;
    assert!(
        c.positions[v0].x > 0.0 && d.length() < 0.06 && d.y < 0.0,
        "eye vertex {d} from the joint"
    );

    // Mirror symmetry: a sample of vertices each has a mirror-image vertex nearby whose
    // main joint is the mirrored joint.
    let mirror = moco::body::skeleton::mirror_joint;
    let mut worst = 0.0f32;
    for v in (0..c.vertex_count()).step_by(37) {
        let p = c.positions[v];
        let m = Vec3::new(-p.x, p.y, p.z);
        let (best, d) = (0..c.vertex_count())
            .map(|u| (u, c.positions[u].distance(m)))
            .min_by(|a, b| a.1.total_cmp(&b.1))
            .unwrap();
        worst = worst.max(d);
        if c.weights[v][0] > 0.6 && c.weights[best][0] > 0.6 {
            assert_eq!(
                mirror(c.joints[v][0] as usize),
                c.joints[best][0] as usize,
                "vertex {v} at {p} vs its mirror {best}"
            );
        }
    }
    assert!(worst < 0.01, "a vertex is {worst} m from any mirror image");
}

#[test]
fn mesh_is_closed_and_outward_facing() {
    let c = human();
    // Signed volume of the triangles (outward normals → positive): a human's ~0.06 m³.
    let mut volume = 0.0f64;
    for t in c.indices.chunks_exact(3) {
        let (a, b, d) = (
            c.positions[t[0] as usize],
            c.positions[t[1] as usize],
            c.positions[t[2] as usize],
        );
        volume += a.dot(b.cross(d)) as f64 / 6.0;
    }
    assert!((0.04..0.1).contains(&volume), "volume {volume} m³");
    // Normals of belly vertices point forward (−Y), of the back backward.
    let rest = c.rest_joint_positions;
    let spine = rest[j("spine2")];
    let mut front = 0;
    let mut total = 0;
    for v in 0..c.vertex_count() {
        let p = c.positions[v];
        if (p.z - spine.z).abs() < 0.03 && p.x.abs() < 0.03 {
            total += 1;
            let outward = (p - spine).with_z(0.0).normalize();
            if c.normals[v].dot(outward) > 0.5 {
                front += 1;
            }
        }
    }
    assert!(
        total > 4 && front == total,
        "{front} of {total} torso normals point outward"
    );
}

#[test]
fn skinning_at_rest_is_the_rest_mesh_and_a_walk_keeps_the_feet_on_the_floor() {
    let c = human();
    let skeleton = c.skeleton.clone();
    let rest_pose = fk_frame(&skeleton, &[Quat::IDENTITY; JOINT_COUNT], Vec3::ZERO);
    let skinned = c.skin(&world_from_joint(&rest_pose));
    let err = skinned
        .iter()
        .zip(&c.positions)
        .map(|(a, b)| a.distance(*b))
        .fold(0.0, f32::max);
    assert!(err < 1e-5, "rest skinning moved a vertex {err} m");

    // A real walk (Bandai Namco), retargeted and grounded: in every frame the lowest
    // vertex is on the floor, the body upright and moved along the walk.
    let walk = load_bvh_motion(Path::new("tests/fixtures/bandai_walk_normal.bvh"), &skeleton).unwrap();
    let poses = walk.poses(&skeleton);
    let mut lows = Vec::new();
    for (f, pose) in poses.iter().enumerate().step_by(10) {
        let mesh = c.skin(&world_from_joint(pose));
        let (lo, hi) = bbox(&mesh);
        lows.push(lo.z);
        assert!(
            (1.45..1.8).contains(&(hi.z - lo.z)),
            "frame {f}: height {}",
            hi.z - lo.z
        );
        // Each hand's vertices follow its wrist joint.
        for side in ["left", "right"] {
            let w = j(&format!("{side}_wrist"));
            let near = (0..c.vertex_count())
                .filter(|&v| c.joints[v][0] as usize == w)
                .map(|v| mesh[v].distance(pose.positions[w]))
                .fold(0.0, f32::max);
            assert!(near < 0.15, "frame {f}: {side} hand vertex {near} m from the wrist");
        }
        // Arms hang down while walking: wrists well below shoulders, hands with them.
        let lw = pose.positions[j("left_wrist")];
        assert!(lw.z < pose.positions[j("left_shoulder")].z - 0.3, "frame {f}");
    }
    for (k, low) in lows.iter().enumerate() {
        assert!(low.abs() < 0.04, "frame {}: lowest vertex at z = {low}", k * 10);
    }
}

#[test]
fn missing_assets_say_run_setup() {
    let dir = tempfile::tempdir().unwrap();
    let e = Character::default_human(dir.path()).unwrap_err();
    assert!(matches!(e, CharacterError::MissingAssets { .. }));
    let msg = e.to_string();
    assert!(msg.contains("base.obj") && msg.contains("scripts/setup"), "{msg}");
    // A truncated OBJ names the file and line.
    let anny = dir.path().join("anny");
    std::fs::create_dir_all(anny.join("3dobjs")).unwrap();
    std::fs::create_dir_all(anny.join("rigs/standard")).unwrap();
    for f in [
        "rig.game_engine.json",
        "weights.game_engine.json",
        "weights.default.json",
    ] {
        std::fs::copy(
            Path::new("assets/anny/rigs/standard").join(f),
            anny.join("rigs/standard").join(f),
        )
        .unwrap();
    }
    std::fs::write(anny.join("3dobjs/base.obj"), "v 0 0 0\nv 1 0\n").unwrap();
    let msg = Character::default_human(dir.path()).unwrap_err().to_string();
    assert!(msg.contains("base.obj:2"), "{msg}");
}

// ---------------------------------------------------------------------------------------
// SMPL-X model files: a small synthetic model with SMPL-X's keys, dtypes and layouts.

mod smplx_file {
    use std::io::Write;
    use std::path::Path;

    use glam::Vec3;
    use moco::body::{Skeleton, JOINT_COUNT, PARENTS};
    use moco::motion::npz::{write_npy, z_up_from_y_up};

    /// An npz entry after a test's mutation (None: left out): shape, bytes, dtype.
    pub type Entry = Option<(Vec<usize>, Vec<u8>, String)>;
    /// A test's change to one entry: (name, shape, bytes, dtype) → what to write.
    pub type Mutation = dyn Fn(&str, Vec<usize>, Vec<u8>, &str) -> Entry;

    pub const PER_JOINT: usize = 4;
    pub const VERTS: usize = JOINT_COUNT * PER_JOINT;
    pub const BETAS: usize = 10;
    pub const EXPRESSIONS: usize = 10;

    /// Tetrahedron corners around a joint (Y-up, SMPL-X's frame), 2 cm across.
    pub fn corner(k: usize) -> Vec3 {
        [
            Vec3::new(0.01, 0.01, 0.01),
            Vec3::new(-0.01, -0.01, 0.01),
            Vec3::new(-0.01, 0.01, -0.01),
            Vec3::new(0.01, -0.01, -0.01),
        ][k]
    }

    /// SMPL-X-like joints in Y-up: our rest skeleton turned back to Y-up, scaled 1.05,
    /// with the pelvis 0.3 m below the origin as in SMPL-X.
    pub fn joints_y_up() -> Vec<Vec3> {
        let back = z_up_from_y_up().conjugate();
        Skeleton::rest()
            .rest_positions()
            .iter()
            .map(|p| back * (*p * 1.05) + Vec3::new(0.0, -0.3, 0.0))
            .collect()
    }

    fn f64s(v: &[f64]) -> Vec<u8> {
        v.iter().flat_map(|x| x.to_le_bytes()).collect()
    }

    /// Writes the model; `mutate(name, shape, bytes)` may alter or drop (None) an entry.
    pub fn write(path: &Path, mutate: impl Fn(&str, Vec<usize>, Vec<u8>, &str) -> Entry) {
        let joints = joints_y_up();
        let mut v = Vec::new();
        for j in 0..JOINT_COUNT {
            for k in 0..PER_JOINT {
                let p = joints[j] + corner(k);
                v.extend([p.x as f64, p.y as f64, p.z as f64]);
            }
        }
        let mut faces: Vec<u32> = Vec::new();
        for j in 0..JOINT_COUNT as u32 {
            let b = j * PER_JOINT as u32;
            faces.extend([b, b + 1, b + 2, b, b + 3, b + 1, b, b + 2, b + 3, b + 1, b + 3, b + 2]);
        }
        let mut regressor = vec![0f64; JOINT_COUNT * VERTS];
        let mut weights = vec![0f64; VERTS * JOINT_COUNT];
        for j in 0..JOINT_COUNT {
            for k in 0..PER_JOINT {
                let vtx = j * PER_JOINT + k;
                regressor[j * VERTS + vtx] = 0.25;
                // Mostly its joint, a little its parent (and five tiny ones, dropped).
                if j == 0 {
                    weights[vtx * JOINT_COUNT] = 1.0;
                } else {
                    weights[vtx * JOINT_COUNT + j] = 0.75;
                    weights[vtx * JOINT_COUNT + PARENTS[j] as usize] = 0.2;
                    for t in 0..5 {
                        weights[vtx * JOINT_COUNT + (j + 1 + t) % JOINT_COUNT] += 0.01;
                    }
                }
            }
        }
        // shapedirs V × 3 × (10 + 10): expression c lifts (SMPL-X +Y) the vertices of joint
        // 15 (head) by (c + 1) mm; shape directions push along X (ignored by the loader).
        let k_dirs = BETAS + EXPRESSIONS;
        let mut dirs = vec![0f64; VERTS * 3 * k_dirs];
        for vtx in 0..VERTS {
            for b in 0..BETAS {
                dirs[(vtx * 3) * k_dirs + b] = 0.01;
            }
            if vtx / PER_JOINT == 15 {
                for c in 0..EXPRESSIONS {
                    dirs[(vtx * 3 + 1) * k_dirs + BETAS + c] = 0.001 * (c + 1) as f64;
                }
            }
        }
        let mut kintree: Vec<i64> = PARENTS
            .iter()
            .map(|&p| if p < 0 { 4294967295 } else { p as i64 })
            .collect();
        kintree.extend(0..JOINT_COUNT as i64);
        let entries: Vec<(&str, Vec<usize>, Vec<u8>, &str)> = vec![
            ("v_template", vec![VERTS, 3], f64s(&v), "<f8"),
            (
                "f",
                vec![faces.len() / 3, 3],
                faces.iter().flat_map(|x| x.to_le_bytes()).collect(),
                "<u4",
            ),
            ("J_regressor", vec![JOINT_COUNT, VERTS], f64s(&regressor), "<f8"),
            ("weights", vec![VERTS, JOINT_COUNT], f64s(&weights), "<f8"),
            ("shapedirs", vec![VERTS, 3, k_dirs], f64s(&dirs), "<f8"),
            (
                "posedirs",
                vec![VERTS, 3, 486],
                f64s(&vec![0.0; VERTS * 3 * 486]),
                "<f8",
            ),
            (
                "kintree_table",
                vec![2, JOINT_COUNT],
                kintree.iter().flat_map(|x| x.to_le_bytes()).collect(),
                "<i8",
            ),
        ];
        let file = std::fs::File::create(path).unwrap();
        let mut zip = zip::ZipWriter::new(file);
        for (name, shape, bytes, descr) in entries {
            let Some((shape, bytes, descr)) = mutate(name, shape, bytes, descr) else {
                continue;
            };
            zip.start_file(format!("{name}.npy"), zip::write::SimpleFileOptions::default())
                .unwrap();
            zip.write_all(&write_npy(&descr, &shape, &bytes)).unwrap();
        }
        zip.finish().unwrap();
    }

    pub fn keep(_: &str, s: Vec<usize>, b: Vec<u8>, d: &str) -> Entry {
        Some((s, b, d.to_string()))
    }
}

#[test]
fn smplx_model_loads_z_up_on_its_own_skeleton() {
    use moco::motion::npz::z_up_from_y_up;
    use smplx_file::*;
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("SMPLX_NEUTRAL.npz");
    write(&path, keep);
    let c = Character::from_smplx_npz(&path).unwrap();
    assert_eq!(c.name, "SMPLX_NEUTRAL");
    assert_eq!(c.vertex_count(), VERTS);
    assert_eq!(c.indices.len(), JOINT_COUNT * 4 * 3);
    // Joints: the regressed tetrahedron centres, turned Z-up, pelvis at the origin: our
    // rest skeleton scaled by 1.05.
    let ours = Skeleton::rest().rest_positions();
    for jj in 0..JOINT_COUNT {
        assert!(
            (c.rest_joint_positions[jj] - ours[jj] * 1.05).length() < 1e-5,
            "joint {jj}"
        );
    }
    assert_eq!(c.skeleton.rest_positions(), c.rest_joint_positions);
    // Vertices: the Y-up corners turned Z-up around their joint.
    let axes = z_up_from_y_up();
    let v = 20 * PER_JOINT + 2; // left wrist, corner 2
    assert!((c.positions[v] - (c.rest_joint_positions[20] + axes * corner(2))).length() < 1e-5);
    // Weights: top four kept (0.75, 0.2, 0.01, 0.01) and renormalised.
    assert_eq!(c.joints[v][0] as usize, 20);
    assert_eq!(c.joints[v][1] as usize, 18);
    assert!((c.weights[v].iter().sum::<f32>() - 1.0).abs() < 1e-6);
    assert!((c.weights[v][0] - 0.75 / 0.97).abs() < 1e-5);
    // Triangles keep the file's vertex order (a rotation keeps the winding).
    assert_eq!(&c.indices[..6], &[0, 1, 2, 0, 3, 1]);

    // Expressions: 10 of them; coefficient c lifts the head's vertices by (c + 1) mm in +Z.
    let shapes = c.expressions.as_ref().unwrap();
    assert_eq!(shapes.count, EXPRESSIONS);
    let mut coeffs = vec![0.0; 100];
    coeffs[2] = 2.0;
    let moved = c.rest_positions_with_expressions(&coeffs);
    let head_v = 15 * PER_JOINT;
    assert!((moved[head_v] - c.positions[head_v] - Vec3::new(0.0, 0.0, 0.006)).length() < 1e-6);
    assert_eq!(moved[0], c.positions[0]);

    // Skinning: the left elbow bent 90° about Z carries the wrist's tetrahedron with it.
    let mut local = [Quat::IDENTITY; JOINT_COUNT];
    local[18] = Quat::from_rotation_z(std::f32::consts::FRAC_PI_2);
    let pose = fk_frame(&c.skeleton, &local, Vec3::new(0.0, 0.0, 1.0));
    let mesh = c.skin(&world_from_joint(&pose));
    let expected = pose.positions[20] + pose.rotations[20] * (c.positions[v] - c.rest_joint_positions[20]);
    // Mostly (0.77) on the wrist, which moved rigidly; the elbow share moves the same way.
    assert!((mesh[v] - expected).length() < 0.01, "{} vs {expected}", mesh[v]);
}

#[test]
fn broken_smplx_files_say_which_file_and_key() {
    use smplx_file::*;
    let dir = tempfile::tempdir().unwrap();
    let err = |name: &str, mutate: &Mutation| {
        let path = dir.path().join(name);
        write(&path, mutate);
        let e = Character::from_smplx_npz(&path).unwrap_err().to_string();
        assert!(e.contains(name), "{e}");
        e
    };
    let e = err("no_regressor.npz", &|n, s, b, d| {
        (n != "J_regressor").then(|| (s, b, d.to_string()))
    });
    assert!(e.contains("`J_regressor`"), "{e}");
    let e = err("bad_weights.npz", &|n, s, b, d| {
        if n == "weights" {
            Some((vec![VERTS, 54], b[..VERTS * 54 * 8].to_vec(), d.to_string()))
        } else {
            Some((s, b, d.to_string()))
        }
    });
    assert!(e.contains("`weights`") && e.contains("[220, 54]"), "{e}");
    let e = err("bad_tree.npz", &|n, s, mut b, d| {
        if n == "kintree_table" {
            b[8 * 5..8 * 6].copy_from_slice(&3i64.to_le_bytes());
        }
        Some((s, b, d.to_string()))
    });
    assert!(e.contains("`kintree_table`") && e.contains("joint 5"), "{e}");
    let e = err("bad_face.npz", &|n, s, mut b, d| {
        if n == "f" {
            b[..4].copy_from_slice(&9999u32.to_le_bytes());
        }
        Some((s, b, d.to_string()))
    });
    assert!(e.contains("`f`") && e.contains("9999"), "{e}");
    // Not a zip at all, and a missing file.
    let junk = dir.path().join("junk.npz");
    std::fs::write(&junk, b"this is not an npz").unwrap();
    let e = Character::from_smplx_npz(&junk).unwrap_err().to_string();
    assert!(e.contains("junk.npz") && e.contains("zip"), "{e}");
    let e = Character::from_smplx_npz(&dir.path().join("SMPLX_MALE.npz"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("SMPLX_MALE.npz"), "{e}");
}
