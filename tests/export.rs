//! Export: glTF (checked by the Khronos glTF-Validator and read back with the gltf
//! crate), BVH (re-parsed), retargeting onto a user's rig, Blender imports, bad inputs.

use std::path::{Path, PathBuf};
use std::process::Command;

use glam::{Quat, Vec3};
use moco::body::{Skeleton, JOINT_COUNT, JOINT_NAMES};
use moco::export::gltf::{self as gx, GltfOptions};
use moco::motion::retarget::load_bvh_motion;
use moco::motion::Motion;

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures").join(name)
}

/// The Bandai walk (3 s at 30 fps), retargeted onto our skeleton: real motion.
fn walk() -> Motion {
    load_bvh_motion(&fixture("bandai_walk_normal.bvh"), &Skeleton::rest()).expect("fixture loads")
}

/// Runs the glTF-Validator (scripts/gltf_validate.js over tools/node_modules, installed
/// by scripts/setup) and returns its report.
fn validate(path: &Path) -> serde_json::Value {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/gltf_validate.js");
    let out = Command::new("node")
        .arg(&script)
        .arg(path)
        .output()
        .expect("node runs (scripts/setup installs it)");
    assert!(
        out.status.success(),
        "validator failed on {}: {}",
        path.display(),
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("the validator prints JSON")
}

/// Asserts a clean report (0 errors, 0 warnings) and returns it.
fn assert_valid(path: &Path) -> serde_json::Value {
    let report = validate(path);
    let issues = &report["issues"];
    let messages: Vec<String> = issues["messages"]
        .as_array()
        .map(|m| {
            m.iter()
                .map(|x| format!("{} {} {} {}", x["severity"], x["code"], x["pointer"], x["message"]))
                .collect()
        })
        .unwrap_or_default();
    assert_eq!(issues["numErrors"], 0, "{}: {messages:#?}", path.display());
    assert_eq!(issues["numWarnings"], 0, "{}: {messages:#?}", path.display());
    eprintln!(
        "validator on {}: {} errors, {} warnings, {} infos, {} hints; {messages:?}",
        path.file_name().unwrap_or_default().to_string_lossy(),
        issues["numErrors"],
        issues["numWarnings"],
        issues["numInfos"],
        issues["numHints"]
    );
    report
}

#[test]
fn skeleton_only_glb_and_gltf_pass_the_validator() {
    let dir = tempfile::tempdir().unwrap();
    let m = walk();
    let opts = GltfOptions {
        skeleton_only: true,
        ..Default::default()
    };
    let glb = dir.path().join("walk skeleton.glb");
    gx::write_glb(&glb, &m, None, &opts).unwrap();
    let report = assert_valid(&glb);
    assert_eq!(report["info"]["animationCount"], 1);
    for placement in [gx::BufferPlacement::Embedded, gx::BufferPlacement::Sidecar] {
        let path = dir.path().join(format!("walk {placement:?}.gltf"));
        gx::write_gltf(&path, &m, None, &opts, placement).unwrap();
        assert_valid(&path);
        assert_eq!(
            dir.path().join(format!("walk {placement:?}.bin")).exists(),
            placement == gx::BufferPlacement::Sidecar
        );
    }
}

/// Reads our GLB back with the gltf crate: node names and hierarchy, key times, and
/// every joint's rotation (after undoing the basis change) against the resampled take.
#[test]
fn glb_round_trips_through_the_gltf_crate() {
    let m = walk();
    for fps in [30.0f32, 20.0] {
        let opts = GltfOptions {
            fps,
            skeleton_only: true,
            ..Default::default()
        };
        let bytes = gx::glb_bytes(&m, None, &opts).unwrap();
        assert_eq!(bytes, gx::glb_bytes(&m, None, &opts).unwrap(), "deterministic bytes");
        let (doc, buffers, _) = gltf::import_slice(&bytes).unwrap();
        let expected = gx::prepared_take(&m, fps, false, "take").unwrap();
        if fps == 30.0 {
            // The BVH's 30.00003 fps counts as 30: no frame is dropped.
            assert_eq!(expected.frame_count(), m.frame_count());
        } else {
            assert_eq!(expected, m.resampled(fps));
        }
        let frames = expected.frame_count();
        assert!(frames > 50, "{frames}");
        let nodes: Vec<_> = doc.nodes().collect();
        for j in 0..JOINT_COUNT {
            assert_eq!(nodes[j].name(), Some(JOINT_NAMES[j]));
        }
        let skin = doc.skins().next().unwrap();
        assert_eq!(skin.joints().count(), JOINT_COUNT);
        let anim = doc.animations().next().unwrap();
        let c = gx::gltf_from_moco();
        let mut rotations_checked = 0;
        for ch in anim.channels() {
            let reader = ch.reader(|b| Some(&buffers[b.index()]));
            let times: Vec<f32> = reader.read_inputs().unwrap().collect();
            assert_eq!(times.len(), frames);
            for (k, t) in times.iter().enumerate() {
                assert!((t - k as f32 / fps).abs() < 1e-5);
            }
            let j = ch.target().node().index();
            match reader.read_outputs().unwrap() {
                gltf::animation::util::ReadOutputs::Rotations(r) => {
                    for (f, q) in r.into_f32().enumerate() {
                        let q = c.conjugate() * Quat::from_array(q) * c;
                        let want = expected.frame_rotations(f)[j];
                        let q = if q.dot(want) < 0.0 { -q } else { q };
                        let err = (q - want).to_array().iter().fold(0f32, |a, d| a.max(d.abs()));
                        assert!(err < 1e-4, "joint {} frame {f}: {q:?} vs {want:?}", JOINT_NAMES[j]);
                    }
                    rotations_checked += 1;
                }
                gltf::animation::util::ReadOutputs::Translations(t) => {
                    assert_eq!(j, 0);
                    for (f, p) in t.enumerate() {
                        let p = c.conjugate() * Vec3::from(p);
                        assert!((p - expected.root_translation[f]).length() < 1e-5);
                    }
                }
                _ => {}
            }
        }
        assert_eq!(rotations_checked, JOINT_COUNT);
    }
}

fn default_human() -> moco::body::character::Character {
    let assets = Path::new(env!("CARGO_MANIFEST_DIR")).join("assets");
    moco::body::character::Character::default_human(&assets).expect("scripts/setup installs assets/anny")
}

#[test]
fn skinned_character_glb_passes_the_validator() {
    let dir = tempfile::tempdir().unwrap();
    let m = walk();
    let human = default_human();
    let path = dir.path().join("walk.glb");
    gx::write_glb(&path, &m, Some(&human), &GltfOptions::default()).unwrap();
    let report = assert_valid(&path);
    let info = &report["info"];
    assert_eq!(info["animationCount"], 1);
    let (doc, _, _) = gltf::import(&path).unwrap();
    let mesh = doc.meshes().next().unwrap();
    let prim = mesh.primitives().next().unwrap();
    assert_eq!(
        prim.get(&gltf::Semantic::Positions).unwrap().count(),
        human.vertex_count()
    );
    // The skinned mesh node sits at the scene root, untransformed.
    let scene = doc.default_scene().unwrap();
    let mesh_node = scene.nodes().find(|n| n.mesh().is_some()).unwrap();
    assert!(mesh_node.skin().is_some());
    assert_eq!(mesh_node.transform().matrix(), glam::Mat4::IDENTITY.to_cols_array_2d());
    // In place: same file shape, the pelvis never leaves the vertical axis.
    let opts = GltfOptions {
        in_place: true,
        ..Default::default()
    };
    let bytes = gx::glb_bytes(&m, Some(&human), &opts).unwrap();
    let (doc, buffers, _) = gltf::import_slice(&bytes).unwrap();
    let anim = doc.animations().next().unwrap();
    let ch = anim
        .channels()
        .find(|c| c.target().property() == gltf::animation::Property::Translation)
        .unwrap();
    let t: Vec<[f32; 3]> = match ch.reader(|b| Some(&buffers[b.index()])).read_outputs().unwrap() {
        gltf::animation::util::ReadOutputs::Translations(t) => t.collect(),
        _ => unreachable!(),
    };
    // glTF x and z are our horizontal axes.
    assert!(t.iter().all(|p| p[0] == 0.0 && p[2] == 0.0));
    assert!(t.iter().any(|p| p[1] > 0.8), "the pelvis stays at hip height");
}

mod rig_checks {
    use super::*;
    use moco::export::rig::{self, BoneMap, Rig};
    use std::collections::BTreeMap;

    pub fn robot() -> Rig {
        Rig::load(&fixture("rigs/RobotExpressive.glb")).unwrap()
    }

    /// World matrices of every node of a glTF at key `frame` of its first animation (at
    /// rest for `None`).
    pub fn posed_world(
        doc: &gltf::Document,
        buffers: &[gltf::buffer::Data],
        frame: impl Into<Option<usize>>,
    ) -> Vec<glam::Mat4> {
        let frame: Option<usize> = frame.into();
        let mut trs: Vec<(Vec3, Quat, Vec3)> = doc
            .nodes()
            .map(|n| {
                let (t, r, s) = n.transform().decomposed();
                (Vec3::from(t), Quat::from_array(r), Vec3::from(s))
            })
            .collect();
        let channels: Vec<gltf::animation::Channel> = match frame {
            Some(_) => doc.animations().next().unwrap().channels().collect(),
            None => Vec::new(),
        };
        let frame = frame.unwrap_or(0);
        for ch in channels {
            let n = ch.target().node().index();
            let reader = ch.reader(|b| Some(&buffers[b.index()]));
            match reader.read_outputs().unwrap() {
                gltf::animation::util::ReadOutputs::Rotations(r) => {
                    trs[n].1 = Quat::from_array(r.into_f32().nth(frame).unwrap())
                }
                gltf::animation::util::ReadOutputs::Translations(mut t) => trs[n].0 = Vec3::from(t.nth(frame).unwrap()),
                _ => {}
            }
        }
        let mut parent = vec![None; trs.len()];
        for n in doc.nodes() {
            for c in n.children() {
                parent[c.index()] = Some(n.index());
            }
        }
        let mut world: Vec<Option<glam::Mat4>> = vec![None; trs.len()];
        fn get(
            i: usize,
            trs: &[(Vec3, Quat, Vec3)],
            parent: &[Option<usize>],
            world: &mut [Option<glam::Mat4>],
        ) -> glam::Mat4 {
            if let Some(w) = world[i] {
                return w;
            }
            let local = glam::Mat4::from_scale_rotation_translation(trs[i].2, trs[i].1, trs[i].0);
            let w = match parent[i] {
                Some(p) => get(p, trs, parent, world) * local,
                None => local,
            };
            world[i] = Some(w);
            w
        }
        (0..trs.len()).map(|i| get(i, &trs, &parent, &mut world)).collect()
    }

    #[test]
    fn robot_expressive_maps_by_name_and_round_trips_its_map() {
        let robot = robot();
        let map = BoneMap::auto(&robot).unwrap();
        eprintln!("{}", map.to_json());
        eprintln!("unmapped: {:?}", map.unmapped());
        let expect = [
            ("pelvis", "Hips"),
            ("spine1", "Abdomen"),
            ("spine3", "Torso_1"),
            ("neck", "Neck"),
            ("head", "Head"),
            ("left_hip", "UpperLegL"),
            ("right_knee", "LowerLegR"),
            ("left_ankle", "FootL"),
            ("left_collar", "ShoulderL"),
            ("right_shoulder", "UpperArmR"),
            ("left_elbow", "LowerArmL"),
            ("left_index1", "IndexL"),
            ("left_index2", "Index2L"),
            ("right_thumb1", "ThumbR"),
        ];
        for (ours, theirs) in expect {
            assert_eq!(map.bones.get(ours).map(String::as_str), Some(theirs), "{ours}");
        }
        assert_eq!(BoneMap::from_json(&map.to_json(), "map.json").unwrap(), map);
    }

    /// Per foot (left, right), the lowest point of the rig's foot meshes (RobotExpressive's
    /// feet are rigid blocks `FootL_1`/`FootR_1` under the ankle bones) along `up`.
    fn robot_soles(doc: &gltf::Document, buffers: &[gltf::buffer::Data], world: &[glam::Mat4], up: Vec3) -> [f32; 2] {
        let mut out = [f32::INFINITY; 2];
        for n in doc.nodes() {
            let side = match n.name() {
                Some(name) if name.starts_with("FootL") => 0,
                Some(name) if name.starts_with("FootR") => 1,
                _ => continue,
            };
            let Some(mesh) = n.mesh() else { continue };
            for p in mesh.primitives() {
                for v in p.reader(|x| Some(&buffers[x.index()])).read_positions().unwrap() {
                    out[side] = out[side].min(world[n.index()].transform_point3(Vec3::from(v)).dot(up));
                }
            }
        }
        out
    }

    #[test]
    fn robot_expressive_feet_stay_out_of_the_floor_on_planted_frames() {
        use moco::motion::contact::{detect_contacts, plant_feet, ContactSettings};
        // The real walk with its feet planted, as a take leaves the sampler. RobotExpressive's
        // feet are blocks about three times as long as ours, with the ankle low in them:
        // transferred as they were, their toes went 15 cm (our metres) through the floor
        // half the time whenever our foot rolled.
        let sk = Skeleton::rest();
        let mut take = walk().resampled(20.0);
        plant_feet(&mut take, &sk, &ContactSettings::default());
        let contacts = detect_contacts(&take, &sk, &ContactSettings::default());
        let robot = robot();
        let map = BoneMap::auto(&robot).unwrap();
        let opts = GltfOptions::default();
        let anim = rig::retarget(&robot, &map, &take, &opts).unwrap();
        let up = anim.rig_from_moco * Vec3::Z;
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("robot_walk.glb");
        rig::write_retargeted_glb(&path, &robot, &map, &take, &opts).unwrap();
        let (doc, buffers, _) = gltf::import(&path).unwrap();
        // Its floor: where its soles stand at rest (its nodes' own transforms).
        let (orig, orig_buffers, _) = gltf::import(fixture("rigs/RobotExpressive.glb")).unwrap();
        let rest = posed_world(&orig, &orig_buffers, None);
        let floor = robot_soles(&orig, &orig_buffers, &rest, up);
        let floor = floor[0].min(floor[1]);
        let frames = anim.rotations[0].1.len();
        let (mut planted, mut worst, mut highest) = (0, 0.0f32, f32::NEG_INFINITY);
        for f in 0..frames {
            let at20 = ((f as f32 * 20.0 / opts.fps).round() as usize).min(take.frame_count() - 1);
            let soles = robot_soles(&doc, &buffers, &posed_world(&doc, &buffers, f), up);
            for (side, sole) in soles.iter().enumerate() {
                if contacts.heel[side][at20] || contacts.toe[side][at20] {
                    planted += 1;
                    let above_m = (sole - floor) / anim.scale;
                    worst = worst.min(above_m);
                    highest = highest.max(above_m);
                }
            }
        }
        eprintln!("{planted} planted foot-frames: lowest sole {worst:.4} m, highest {highest:.4} m from the floor (our metres)");
        assert!(planted > 40, "{planted}");
        assert!(worst > -0.01, "a planted sole {worst} m below the floor");
        // Planted feet stand on it, not above it.
        assert!(highest < 0.03, "a planted sole {highest} m above the floor");
    }

    #[test]
    fn walk_on_robot_expressive_validates_and_follows_our_limbs() {
        let dir = tempfile::tempdir().unwrap();
        let robot = robot();
        let map = BoneMap::auto(&robot).unwrap();
        let m = walk();
        let opts = GltfOptions::default();
        let path = dir.path().join("robot_walk.glb");
        rig::write_retargeted_glb(&path, &robot, &map, &m, &opts).unwrap();
        assert_valid(&path);
        let bytes = std::fs::read(&path).unwrap();
        assert_eq!(
            bytes,
            rig::retargeted_glb_bytes(&robot, &map, &m, &opts).unwrap(),
            "deterministic bytes"
        );
        // The rig's own JSON survives, extras included (the face's morph target names).
        let out_json: serde_json::Value =
            serde_json::from_slice(&gltf::binary::Glb::from_slice(&bytes).unwrap().json).unwrap();
        let head = out_json["nodes"]
            .as_array()
            .unwrap()
            .iter()
            .find(|n| n["name"] == "Head_2")
            .unwrap();
        assert_eq!(
            head["extras"]["targetNames"],
            serde_json::json!(["Angry", "Surprised", "Sad"])
        );
        let anim = rig::retarget(&robot, &map, &m, &opts).unwrap();
        eprintln!(
            "scale {} rig_from_moco {:?} travel carried by {}",
            anim.scale, anim.rig_from_moco, robot.nodes[anim.translations[0].0].name
        );
        let (doc, buffers, _) = gltf::import(&path).unwrap();
        let (orig, orig_buffers, _) = gltf::import(fixture("rigs/RobotExpressive.glb")).unwrap();
        assert_eq!(doc.animations().count(), 1);
        assert_eq!(doc.meshes().count(), orig.meshes().count());
        assert_eq!(doc.materials().count(), orig.materials().count());
        assert_eq!(doc.skins().count(), orig.skins().count());
        // Mesh data is carried over unchanged.
        for (a, b) in doc.meshes().zip(orig.meshes()) {
            let pa: Vec<[f32; 3]> = a
                .primitives()
                .next()
                .unwrap()
                .reader(|x| Some(&buffers[x.index()]))
                .read_positions()
                .unwrap()
                .collect();
            let pb: Vec<[f32; 3]> = b
                .primitives()
                .next()
                .unwrap()
                .reader(|x| Some(&orig_buffers[x.index()]))
                .read_positions()
                .unwrap()
                .collect();
            assert_eq!(pa, pb);
        }
        let ours = gx::prepared_take(&m, opts.fps, false, "take")
            .unwrap()
            .poses(&Skeleton::rest());
        let bone = |j: usize| anim.bones[&j];
        let b = anim.rig_from_moco;
        let first = posed_world(&doc, &buffers, 0);
        let mut worst = BTreeMap::new();
        let mut lowest = (f32::INFINITY, f32::INFINITY);
        for f in (0..ours.len()).step_by(3) {
            let w = posed_world(&doc, &buffers, f);
            let p = |j: usize| w[bone(j)].w_axis.truncate();
            for (name, a, c) in [
                ("thigh", 1, 4),
                ("shin", 4, 7),
                ("upper arm", 16, 18),
                ("r upper arm", 17, 19),
                ("r shin", 5, 8),
                ("lower spine", 3, 9),
                ("chest to neck", 9, 12),
                ("r thigh", 2, 5),
                ("neck", 12, 15),
            ] {
                let theirs = (p(c) - p(a)).normalize();
                let want = (b * (ours[f].positions[c] - ours[f].positions[a])).normalize();
                let deg = theirs.angle_between(want).to_degrees();
                let e = worst.entry(name).or_insert(0f32);
                *e = e.max(deg);
            }
            // The leg roots travel as ours do, scaled.
            let roots = |w: &[glam::Mat4]| 0.5 * (w[bone(1)].w_axis + w[bone(2)].w_axis).truncate();
            let our_roots = |f: usize| 0.5 * (ours[f].positions[1] + ours[f].positions[2]);
            let travel = roots(&w) - roots(&first);
            let want = anim.scale * (b * (our_roots(f) - our_roots(0)));
            assert!(
                (travel - want).length() < 0.001 * anim.scale,
                "frame {f}: leg roots {travel:?} vs {want:?}"
            );
            let up = b * Vec3::Z;
            for a in [7, 8] {
                lowest.0 = lowest.0.min((p(a).dot(up) - anim.floor) / anim.scale);
                lowest.1 = lowest.1.min(ours[f].positions[a].z);
            }
        }
        eprintln!("worst limb direction errors (degrees): {worst:?}");
        // The stance ankle stands as high over its rest height as ours does over ours
        // (straight legs scale exactly; 1.5 cm of ours allows for the rig's other
        // thigh/shin proportions and its planted soles settled onto its floor).
        let sk = Skeleton::rest();
        let our_rest_ankle = sk.rest_positions()[7].z + sk.rest_pelvis_height();
        let rig_rest_ankle = anim.measurements.sole_height[0].unwrap() / anim.scale;
        let lowest = (lowest.0 - rig_rest_ankle, lowest.1 - our_rest_ankle);
        eprintln!(
            "lowest ankle over its rest height: rig {} m (in our metres), ours {} m",
            lowest.0, lowest.1
        );
        assert!((lowest.0 - lowest.1).abs() < 0.015, "{lowest:?}");
        for (name, deg) in worst {
            // Where this rig's thigh/shin proportions would put its low-set ankle and long
            // foot under its floor, the leg is bent a little to lift it (see
            // `robot_expressive_feet_stay_out_of_the_floor_on_planted_frames`).
            let limit = if name.contains("shin") || name.contains("thigh") {
                5.0
            } else {
                0.5
            };
            assert!(deg < limit, "{name}: {deg}°");
        }
    }
}

/// Our BVH of a real take, re-parsed by our importer, puts every joint where our FK does.
#[test]
fn bvh_of_a_real_take_reparses_to_the_same_world_positions() {
    let s = Skeleton::rest();
    let m = walk();
    for fps in [30.0f32, 24.0] {
        let text = moco::export::bvh::bvh_string(&m, &s, fps).unwrap();
        let b = moco::motion::bvh::Bvh::parse(&text, "take.bvh").unwrap();
        let expected = gx::prepared_take(&m, fps, false, "take").unwrap();
        assert_eq!(b.frame_count(), expected.frame_count());
        assert!((b.fps() - fps).abs() < 1e-3);
        assert_eq!(b.joints.len(), JOINT_COUNT);
        let ours = expected.poses(&s);
        let up = Quat::from_rotation_x(std::f32::consts::FRAC_PI_2);
        let mut worst = 0f32;
        for (f, pose) in ours.iter().enumerate() {
            let p = b.pose(f);
            for (k, joint) in b.joints.iter().enumerate() {
                let j = moco::body::skeleton::joint_index(&joint.name).unwrap();
                worst = worst.max((up * p.positions[k] / 100.0 - pose.positions[j]).length());
            }
        }
        eprintln!("BVH at {fps} fps: worst joint position error {worst:e} m");
        assert!(worst < 1e-4, "{worst}");
    }
}

/// Our own BVH read back as a capture (`moco stick`, pose keys from a file): SMPL-X's
/// names mean other bones than Mixamo's (`left_shoulder` is the upper arm, `left_foot`
/// the toes), and the retargeted take puts the wrists and ankles where ours were.
#[test]
fn our_bvh_retargets_back_onto_our_skeleton() {
    let s = Skeleton::rest();
    let m = walk();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("take.bvh");
    moco::export::bvh::write_bvh(&m, &s, 30.0, &path).unwrap();
    let back = moco::motion::load_motion_file(&path, &s).unwrap();
    let expected = gx::prepared_take(&m, 30.0, false, "take").unwrap().grounded(&s);
    assert_eq!(back.frame_count(), expected.frame_count());
    let (a, b) = (back.poses(&s), expected.poses(&s));
    let mut worst = 0f32;
    for (pa, pb) in a.iter().zip(&b) {
        for j in [7, 8, 18, 19, 20, 21, 15] {
            let (da, db) = (pa.positions[j] - pa.positions[0], pb.positions[j] - pb.positions[0]);
            worst = worst.max((da - db).length());
        }
    }
    eprintln!("our BVH retargeted back: worst limb-end error {worst:.4} m");
    assert!(worst < 0.02, "{worst}");
}

#[test]
fn bad_inputs_give_clear_errors() {
    let dir = tempfile::tempdir().unwrap();
    let m = walk();
    let opts = GltfOptions::default();
    // An unwritable path names the file.
    let nowhere = dir.path().join("no such folder/take.glb");
    let e = gx::write_glb(&nowhere, &m, None, &opts).unwrap_err().to_string();
    assert!(
        e.contains("no such folder/take.glb") && e.contains("cannot write"),
        "{e}"
    );
    let e = moco::export::bvh::write_bvh(&m, &Skeleton::rest(), 30.0, &nowhere.with_extension("bvh"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("take.bvh") && e.contains("cannot write"), "{e}");
    // NaN in the take: which frame and joint.
    let mut bad = m.clone();
    bad.local_rotations[7 * JOINT_COUNT + 18] = Quat::from_xyzw(f32::NAN, 0.0, 0.0, 1.0);
    let out = dir.path().join("nan.glb");
    let e = gx::write_glb(&out, &bad, None, &opts).unwrap_err().to_string();
    assert!(
        e.contains("nan.glb") && e.contains("frame 7") && e.contains("joint 18"),
        "{e}"
    );
    assert!(!out.exists(), "nothing written for a bad take");
    let e = moco::export::bvh::bvh_string(&bad, &Skeleton::rest(), 30.0)
        .unwrap_err()
        .to_string();
    assert!(e.contains("frame 7"), "{e}");
    // A frame rate that is no frame rate.
    let e = gx::glb_bytes(
        &m,
        None,
        &GltfOptions {
            fps: 0.0,
            ..Default::default()
        },
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("frame rate 0"), "{e}");
    // A rig with no recognisable hips: RobotExpressive with its hips renamed.
    let bytes = std::fs::read(fixture("rigs/RobotExpressive.glb")).unwrap();
    let glb = gltf::binary::Glb::from_slice(&bytes).unwrap();
    let text = String::from_utf8(glb.json.to_vec())
        .unwrap()
        .replace("\"name\":\"Hips\"", "\"name\":\"Bone042\"");
    let renamed = gltf::binary::Glb {
        header: glb.header,
        json: std::borrow::Cow::Owned(text.into_bytes()),
        bin: glb.bin.clone(),
    }
    .to_vec()
    .unwrap();
    let rig = moco::export::rig::Rig::from_glb_bytes(&renamed, "nohips.glb").unwrap();
    let e = moco::export::rig::BoneMap::auto(&rig).unwrap_err().to_string();
    assert!(
        e.contains("nohips.glb") && e.contains("hips") && e.contains("Bone042"),
        "{e}"
    );
    // Not a GLB at all; a bone map naming a bone the rig lacks.
    let e = moco::export::rig::Rig::from_glb_bytes(b"{\"asset\":{}}", "rig.gltf")
        .unwrap_err()
        .to_string();
    assert!(e.contains("rig.gltf") && e.contains(".glb"), "{e}");
    let robot = rig_checks::robot();
    let mut map = moco::export::rig::BoneMap::auto(&robot).unwrap();
    map.bones.insert("left_wrist".into(), "HandL_Bone".into());
    let e = moco::export::rig::retarget(&robot, &map, &m, &opts)
        .unwrap_err()
        .to_string();
    assert!(e.contains("HandL_Bone") && e.contains("no bone"), "{e}");
    map.bones.remove("left_wrist");
    map.bones.insert("left_thumb3".into(), "Hips".into());
    let e = moco::export::rig::retarget(&robot, &map, &m, &opts)
        .unwrap_err()
        .to_string();
    assert!(e.contains("mapped twice"), "{e}");
    let e = moco::export::rig::BoneMap::from_json("{\"bones\": 3}", "map.json")
        .unwrap_err()
        .to_string();
    assert!(e.contains("map.json") && e.contains("not a bone map"), "{e}");
}

/// Blender 3.4 (Debian's `blender`, installed by scripts/setup) imports our GLB and BVH
/// headless; scripts/blender_check.py checks bones, frames and the left wrist's world
/// position at the middle frame against our FK, within 1 cm.
#[test]
fn blender_imports_our_glb_and_bvh() {
    let found = Command::new("blender").arg("--version").output();
    assert!(
        found.as_ref().is_ok_and(|o| o.status.success()),
        "blender is not on PATH; run scripts/setup (it installs Debian's blender and python3-numpy)"
    );
    let dir = tempfile::tempdir().unwrap();
    let s = Skeleton::rest();
    let m = walk();
    let fps = 30.0;
    let human = default_human();
    gx::write_glb(&dir.path().join("take.glb"), &m, Some(&human), &GltfOptions::default()).unwrap();
    moco::export::bvh::write_bvh(&m, &s, fps, &dir.path().join("take.bvh")).unwrap();
    let take = gx::prepared_take(&m, fps, false, "take").unwrap();
    let frame = take.frame_count() / 2;
    let wrist = take.poses(&s)[frame].positions[20];
    let expected = serde_json::json!({
        "fps": fps,
        "frames": take.frame_count(),
        "bones": JOINT_COUNT,
        "joint": "left_wrist",
        "frame": frame,
        "position": wrist.to_array(),
        "tolerance_m": 0.01,
        "files": ["take.glb", "take.bvh"],
    });
    let json_path = dir.path().join("expected.json");
    std::fs::write(&json_path, serde_json::to_string_pretty(&expected).unwrap()).unwrap();
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/blender_check.py");
    let out = Command::new("blender")
        .args(["-b", "--factory-startup", "--python-exit-code", "1", "--python"])
        .arg(&script)
        .arg("--")
        .arg(&json_path)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    for line in stdout.lines().filter(|l| l.starts_with("BLENDER_CHECK")) {
        eprintln!("{line}");
    }
    assert!(
        out.status.success() && stdout.contains("BLENDER_CHECK_OK"),
        "blender check failed:\n{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// A character with expression shapes gets morph targets, and the take's expression
/// coefficients (real BEAT2 face capture) become their animated weights.
#[test]
fn expression_shapes_become_animated_morph_weights() {
    use moco::body::character::BlendShapes;
    let s = Skeleton::rest();
    let m = moco::motion::npz::load_beat2(&fixture("beat2_scott_3s.npz"), &s).unwrap();
    assert!(
        m.expressions.iter().any(|e| e.abs() > 0.1),
        "the fixture has real expressions"
    );
    // The default human with a few shapes added for the test: shape k pushes the vertices
    // the jaw drives out along their normals by (k + 1) mm.
    let mut human = default_human();
    let n = human.vertex_count();
    let count = 10;
    let mut offsets = Vec::with_capacity(count * n);
    for k in 0..count {
        for v in 0..n {
            let on_jaw = human.joints[v]
                .iter()
                .zip(&human.weights[v])
                .any(|(&j, &w)| j == 22 && w > 0.0);
            offsets.push(if on_jaw {
                human.normals[v] * 0.001 * (k + 1) as f32
            } else {
                Vec3::ZERO
            });
        }
    }
    assert!(offsets.iter().any(|d| *d != Vec3::ZERO), "some vertices follow the jaw");
    human.expressions = Some(BlendShapes { count, offsets });
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("face.glb");
    gx::write_glb(&path, &m, Some(&human), &GltfOptions::default()).unwrap();
    assert_valid(&path);
    let (doc, buffers, _) = gltf::import(&path).unwrap();
    let mesh = doc.meshes().next().unwrap();
    assert_eq!(mesh.primitives().next().unwrap().morph_targets().count(), count);
    let take = gx::prepared_take(&m, 30.0, false, "take").unwrap();
    let anim = doc.animations().next().unwrap();
    let ch = anim
        .channels()
        .find(|c| c.target().property() == gltf::animation::Property::MorphTargetWeights)
        .expect("a weights channel");
    let w: Vec<f32> = match ch.reader(|b| Some(&buffers[b.index()])).read_outputs().unwrap() {
        gltf::animation::util::ReadOutputs::MorphTargetWeights(w) => w.into_f32().collect(),
        _ => unreachable!(),
    };
    assert_eq!(w.len(), take.frame_count() * count);
    for f in 0..take.frame_count() {
        for k in 0..count {
            assert_eq!(
                w[f * count + k],
                take.expressions[f * moco::motion::EXPRESSION_COUNT + k]
            );
        }
    }
}

/// A 4 s walk loop on the shipped weights (`docs/scenes/loop_walk.scene.json`), exported
/// as GLB, chained three times in Blender by scripts/blender_loop_chain.py: the first and
/// last keys hold the same pose, the cycles meet, and no joint pops at the joins.
#[test]
fn a_walk_loop_chains_three_times_in_blender_without_a_pop() {
    let dir = tempfile::tempdir().unwrap();
    let scene = Path::new(env!("CARGO_MANIFEST_DIR")).join("docs/scenes/loop_walk.scene.json");
    let glb = dir.path().join("loop.glb");
    let out = Command::new(env!("CARGO_BIN_EXE_moco"))
        .arg("generate")
        .arg(&scene)
        .arg("--out")
        .arg(&glb)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/blender_loop_chain.py");
    let json = dir.path().join("chain.json");
    let out = Command::new("blender")
        .args(["-b", "--factory-startup", "--python-exit-code", "1", "--python"])
        .arg(&script)
        .arg("--")
        .arg(&glb)
        .arg(&json)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success() && stdout.contains("BLENDER_LOOP {"),
        "blender loop check failed:\n{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let r: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    eprintln!("{r}");
    assert_eq!(r["keys"], 121);
    assert!(r["first_last_key_max_diff"].as_f64().unwrap() < 1e-5);
    let join = r["join_max_accel_m_per_frame2"].as_f64().unwrap();
    let inside = r["inside_p99_accel_m_per_frame2"].as_f64().unwrap();
    assert!(join < inside, "{join} vs {inside}");
}

/// The same loop imported by Godot 3 (Debian's `godot3`, under Xvfb): the clip is named
/// `take_loop`, which Godot's importer loops, the GLB's extras say so, and the first and
/// last keys of every body track hold the same pose (with root motion the pelvis may
/// turn over a cycle; written in place it may not either).
#[test]
fn a_looped_take_imports_into_godot_as_a_looping_animation() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let scene = root.join("docs/scenes/loop_walk.scene.json");
    // godot3 --version prints its version and exits 255, so being found is the test.
    let have = |cmd: &str| Command::new(cmd).arg("--version").output().is_ok();
    let godot = have("godot3");
    if !godot {
        eprintln!("SKIPPED: godot3 is not installed (scripts/setup installs it: apt-get install godot3)");
    }
    for in_place in [false, true] {
        let dir = tempfile::tempdir().unwrap();
        let project = dir.path().join("project");
        std::fs::create_dir(&project).unwrap();
        let glb = project.join("take.glb");
        let mut cmd = Command::new(env!("CARGO_BIN_EXE_moco"));
        cmd.arg("generate").arg(&scene).arg("--out").arg(&glb);
        if in_place {
            cmd.arg("--in-place");
        }
        let out = cmd.output().unwrap();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        let doc = gltf::Gltf::open(&glb).unwrap();
        let anim = doc.animations().next().unwrap();
        assert_eq!(anim.name(), Some("take_loop"));
        let extras: serde_json::Value = serde_json::from_str(anim.extras().as_ref().unwrap().get()).unwrap();
        assert_eq!(extras["moco"]["loop"], true);
        assert_eq!(extras["moco"]["root_motion"], !in_place);
        if !godot {
            continue;
        }
        std::fs::write(
            project.join("project.godot"),
            "config_version=4\n\n[application]\nconfig/name=\"moco_loop_check\"\n",
        )
        .unwrap();
        // The editor imports the GLB; Godot 3.2 then aborts while quitting and, without a
        // terminal, hangs there. The import it wrote is what counts: wait for it (its
        // .md5 is written last), then stop the editor.
        let mut editor = Command::new("xvfb-run")
            .args(["-a", "godot3", "--path"])
            .arg(&project)
            .args(["--editor", "--quit"])
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .spawn()
            .unwrap();
        let imported = || {
            std::fs::read_dir(project.join(".import"))
                .map(|d| d.flatten().any(|e| e.file_name().to_string_lossy().ends_with(".md5")))
                .unwrap_or(false)
        };
        let started = std::time::Instant::now();
        while !imported() && started.elapsed().as_secs() < 300 && editor.try_wait().unwrap().is_none() {
            std::thread::sleep(std::time::Duration::from_millis(250));
        }
        std::thread::sleep(std::time::Duration::from_millis(500));
        let _ = Command::new("pkill").arg("-f").arg(project.as_os_str()).status();
        let _ = editor.kill();
        let _ = editor.wait();
        assert!(imported(), "Godot did not import {} in 300 s", glb.display());
        let out = Command::new("timeout")
            .args(["300", "xvfb-run", "-a", "godot3", "--no-window", "--path"])
            .arg(&project)
            .arg("-s")
            .arg(root.join("scripts/godot_loop_check.gd"))
            .output()
            .unwrap();
        let stdout = String::from_utf8_lossy(&out.stdout);
        let line = stdout
            .lines()
            .find_map(|l| l.strip_prefix("GODOT_LOOP "))
            .unwrap_or_else(|| panic!("no GODOT_LOOP line: {stdout}"));
        eprintln!("in place {in_place}: {line}");
        let v: serde_json::Value = serde_json::from_str(line).unwrap();
        let a = &v["animations"][0];
        assert_eq!(a["name"], "take_loop", "{line}");
        assert_eq!(a["loop"], true, "{line}");
        let gaps = a["rotation_gaps"].as_object().unwrap();
        assert!(gaps.len() >= 22, "{line}");
        for (track, gap) in gaps {
            let gap = gap.as_f64().unwrap();
            if track.ends_with(":pelvis") && !in_place {
                continue;
            }
            assert!(gap < 0.02, "{track}: first and last keys {gap} rad apart");
        }
    }
}
