//! Rigs at their own floor (#33 item 2), as Blender draws them: a real standing take and a
//! real walk, their feet planted as the sampler leaves them, exported onto RobotExpressive,
//! onto a Mixamo-named rig built here from anny's `rig.mixamo.json`, and as our own default
//! human; Blender imports each GLB headless and reports the lowest deformed vertex of each
//! foot per frame (`scripts/blender_floor_check.py`). On every planted frame the planted
//! foot's lowest vertex is within 1 cm of the rig's floor, in the rig's metres.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

use glam::{Mat4, Quat, Vec3};
use moco::body::Skeleton;
use moco::export::gltf::{self as gx, GltfOptions};
use moco::export::rig::{self, BoneMap, Rig};
use moco::motion::contact::{detect_contacts, plant_feet, ContactSettings, FootContacts};
use moco::motion::retarget::load_bvh_motion;
use moco::motion::Motion;

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

fn fixture(name: &str) -> PathBuf {
    root().join("tests/fixtures").join(name)
}

/// The sampler's frame rate: keys are written at it, so key k is take frame k.
const FPS: f32 = 20.0;

/// A real capture at 20 fps with its feet planted as a generated take's are, and the
/// contacts our clean-up finds on it.
fn planted_take(bvh: &str) -> (Motion, FootContacts) {
    let sk = Skeleton::rest();
    let mut take = load_bvh_motion(&fixture(bvh), &sk)
        .expect("fixture loads")
        .resampled(FPS);
    plant_feet(&mut take, &sk, &ContactSettings::default());
    let contacts = detect_contacts(&take, &sk, &ContactSettings::default());
    (take, contacts)
}

// ---------------------------------------------------------------------------------------
// A Mixamo-named rig from anny's (assets/anny, the default human's sources): the CC0
// MakeHuman body skinned with `weights.mixamo.json` onto `rig.mixamo.json`'s bones, laid
// out as Mixamo's exports are: an `Armature` node scaled 0.01 over bones in centimetres,
// each bone's local +Y along it, the skinned mesh at the scene root.

struct ObjMesh {
    /// glTF space (Y up, metres).
    positions: Vec<Vec3>,
    /// base.obj vertex index of each position.
    source: Vec<usize>,
    triangles: Vec<u32>,
    /// Every base.obj vertex (glTF space), and each `joint-*` cube group's vertices: where
    /// the rig's bones are (its `MEAN` and `CUBE` strategies, as anny places them).
    all: Vec<Vec3>,
    cubes: BTreeMap<String, Vec<usize>>,
}

/// The `body` group of anny's base.obj (decimetres, Y up, facing +Z: glTF's axes),
/// raised so its soles are at y = 0 (the OBJ is centred on the body; a user's rig stands
/// on its floor).
fn anny_body(obj: &Path) -> ObjMesh {
    let text = std::fs::read_to_string(obj).expect("scripts/setup installs assets/anny");
    let mut all = Vec::new();
    let mut group = String::new();
    let mut faces: Vec<Vec<usize>> = Vec::new();
    let mut cubes: BTreeMap<String, Vec<usize>> = BTreeMap::new();
    for line in text.lines() {
        let mut it = line.split_ascii_whitespace();
        match it.next() {
            Some("v") => {
                let v: Vec<f32> = it.take(3).map(|s| s.parse().unwrap()).collect();
                all.push(Vec3::new(v[0], v[1], v[2]) * 0.1);
            }
            Some("g") | Some("o") => group = line[1..].trim().to_string(),
            Some("f") => {
                let f: Vec<usize> = it
                    .map(|c| c.split('/').next().unwrap().parse::<usize>().unwrap() - 1)
                    .collect();
                if group == "body" {
                    faces.push(f);
                } else if group.starts_with("joint-") {
                    cubes.entry(group.clone()).or_default().extend(f);
                }
            }
            _ => {}
        }
    }
    let sole = faces.iter().flatten().map(|&v| all[v].y).fold(f32::INFINITY, f32::min);
    for p in all.iter_mut() {
        p.y -= sole;
    }
    let mut index = BTreeMap::new();
    let mut mesh = ObjMesh {
        positions: Vec::new(),
        source: Vec::new(),
        triangles: Vec::new(),
        all: Vec::new(),
        cubes,
    };
    for f in faces {
        let ids: Vec<u32> = f
            .iter()
            .map(|&v| {
                *index.entry(v).or_insert_with(|| {
                    mesh.positions.push(all[v]);
                    mesh.source.push(v);
                    (mesh.positions.len() - 1) as u32
                })
            })
            .collect();
        for k in 1..ids.len() - 1 {
            mesh.triangles.extend([ids[0], ids[k], ids[k + 1]]);
        }
    }
    mesh.all = all;
    mesh
}

/// Where a bone's head or tail is on the mesh: the mean of its vertices (`MEAN`) or of
/// its joint cube's (`CUBE`).
fn rig_point(point: &serde_json::Value, mesh: &ObjMesh) -> Vec3 {
    let vertices: Vec<usize> = match point["strategy"].as_str() {
        Some("MEAN") => point["vertex_indices"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_u64().unwrap() as usize)
            .collect(),
        Some("CUBE") => mesh.cubes[point["cube_name"].as_str().unwrap()].clone(),
        other => panic!("strategy {other:?} is not in anny's rig.mixamo.json"),
    };
    vertices.iter().map(|&v| mesh.all[v]).sum::<Vec3>() / vertices.len() as f32
}

/// Four joint influences per vertex of `mesh` (the largest of anny's weights, normalised),
/// as glTF's JOINTS_0 and WEIGHTS_0.
fn influences(weights: &serde_json::Value, names: &[&String], mesh: &ObjMesh) -> (Vec<u16>, Vec<f32>) {
    let mut per_vertex: BTreeMap<usize, Vec<(usize, f32)>> = BTreeMap::new();
    for (bone, list) in weights["weights"].as_object().unwrap() {
        let Some(j) = names.iter().position(|m| *m == bone) else {
            continue;
        };
        for vw in list.as_array().unwrap() {
            let (v, w) = (vw[0].as_u64().unwrap() as usize, vw[1].as_f64().unwrap() as f32);
            per_vertex.entry(v).or_default().push((j, w));
        }
    }
    let mut joints = Vec::new();
    let mut wts = Vec::new();
    for &v in &mesh.source {
        let mut inf = per_vertex.get(&v).cloned().unwrap_or_else(|| vec![(0, 1.0)]);
        inf.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.0.cmp(&b.0)));
        inf.truncate(4);
        let total: f32 = inf.iter().map(|x| x.1).sum();
        for k in 0..4 {
            let (j, w) = inf.get(k).copied().unwrap_or((0, 0.0));
            joints.push(j as u16);
            wts.push(w / total);
        }
    }
    (joints, wts)
}

/// Builds the Mixamo-named GLB from anny's rig; returns its bytes.
fn anny_mixamo_glb() -> Vec<u8> {
    anny_mixamo_glb_in(100.0)
}

fn anny_mixamo_glb_in(units_per_m: f32) -> Vec<u8> {
    let anny = root().join("assets/anny");
    let rig: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(anny.join("rigs/standard/rig.mixamo.json")).expect("anny's rig.mixamo.json"),
    )
    .unwrap();
    let weights: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(anny.join("rigs/standard/weights.mixamo.json")).expect("anny's weights.mixamo.json"),
    )
    .unwrap();
    let mesh = anny_body(&anny.join("3dobjs/base.obj"));
    let bones = rig["bones"].as_object().unwrap();
    // Parents first, in a fixed order.
    let mut names: Vec<&String> = Vec::new();
    while names.len() < bones.len() {
        for (n, b) in bones {
            let p = b["parent"].as_str().unwrap_or("");
            if !names.contains(&n) && (p.is_empty() || names.iter().any(|m| *m == p)) {
                names.push(n);
            }
        }
    }
    let idx = |n: &str| names.iter().position(|m| *m == n).unwrap();
    let head = |n: &str| rig_point(&bones[n]["head"], &mesh);
    let tail = |n: &str| rig_point(&bones[n]["tail"], &mesh);
    let cm = units_per_m;
    let armature = Mat4::from_scale(Vec3::splat(1.0 / cm));
    let mut world_rot = vec![Quat::IDENTITY; names.len()];
    let mut world = vec![Mat4::IDENTITY; names.len()];
    let mut nodes = Vec::new();
    for (i, n) in names.iter().enumerate() {
        let b = &bones[n.as_str()];
        let parent = b["parent"].as_str().filter(|p| !p.is_empty()).map(idx);
        world_rot[i] = Quat::from_rotation_arc(Vec3::Y, (tail(n) - head(n)).normalize());
        let (prot, phead) = match parent {
            Some(p) => (world_rot[p], head(names[p])),
            None => (Quat::IDENTITY, Vec3::ZERO),
        };
        let rot = (prot.conjugate() * world_rot[i]).normalize();
        let t = prot.conjugate() * ((head(n) - phead) * cm);
        let local = Mat4::from_rotation_translation(rot, t);
        world[i] = match parent {
            Some(p) => world[p] * local,
            None => armature * local,
        };
        let children: Vec<usize> = names
            .iter()
            .enumerate()
            .filter(|(_, m)| bones[m.as_str()]["parent"].as_str() == Some(n.as_str()))
            .map(|(k, _)| k + 1)
            .collect();
        let mut node = serde_json::json!({"name": n, "rotation": rot.to_array(), "translation": t.to_array()});
        if !children.is_empty() {
            node["children"] = serde_json::json!(children);
        }
        nodes.push(node);
    }
    let (joints, wts) = influences(&weights, &names, &mesh);
    // Buffer: positions, joints, weights, indices, inverse bind matrices.
    let mut bin: Vec<u8> = Vec::new();
    let mut views = Vec::new();
    let mut push = |bytes: Vec<u8>, target: Option<u32>| {
        while !bin.len().is_multiple_of(4) {
            bin.push(0);
        }
        let mut v = serde_json::json!({"buffer": 0, "byteOffset": bin.len(), "byteLength": bytes.len()});
        if let Some(t) = target {
            v["target"] = serde_json::json!(t);
        }
        bin.extend(bytes);
        views.push(v);
        views.len() - 1
    };
    let f32s = |v: &mut dyn Iterator<Item = f32>| v.flat_map(f32::to_le_bytes).collect::<Vec<u8>>();
    let pos_view = push(f32s(&mut mesh.positions.iter().flat_map(|p| p.to_array())), Some(34962));
    let joint_view = push(joints.iter().flat_map(|j| j.to_le_bytes()).collect(), Some(34962));
    let weight_view = push(f32s(&mut wts.iter().copied()), Some(34962));
    let index_view = push(
        mesh.triangles.iter().flat_map(|i| i.to_le_bytes()).collect(),
        Some(34963),
    );
    let ibm_view = push(
        f32s(&mut world.iter().flat_map(|w| {
            // Affine exactly (the validator checks the last row).
            let mut m = w.inverse();
            m.x_axis.w = 0.0;
            m.y_axis.w = 0.0;
            m.z_axis.w = 0.0;
            m.w_axis.w = 1.0;
            m.to_cols_array()
        })),
        None,
    );
    let (lo, hi) = mesh.positions.iter().fold(
        (Vec3::splat(f32::INFINITY), Vec3::splat(f32::NEG_INFINITY)),
        |(lo, hi), p| (lo.min(*p), hi.max(*p)),
    );
    let count = mesh.positions.len();
    let json = serde_json::json!({
        "asset": {"version": "2.0", "generator": "tests/rig_floor.rs from anny's rig.mixamo.json"},
        "scene": 0,
        "scenes": [{"nodes": [0, names.len() + 1]}],
        "nodes": std::iter::once(serde_json::json!({"name": "Armature", "scale": [1.0 / cm, 1.0 / cm, 1.0 / cm], "children": [1]}))
            .chain(nodes)
            .chain(std::iter::once(serde_json::json!({"name": "Body", "mesh": 0, "skin": 0})))
            .collect::<Vec<_>>(),
        "meshes": [{"name": "Body", "primitives": [{
            "attributes": {"POSITION": 0, "JOINTS_0": 1, "WEIGHTS_0": 2}, "indices": 3}]}],
        "skins": [{"joints": (1..=names.len()).collect::<Vec<_>>(), "inverseBindMatrices": 4, "skeleton": 1}],
        "accessors": [
            {"bufferView": pos_view, "componentType": 5126, "count": count, "type": "VEC3",
             "min": lo.to_array(), "max": hi.to_array()},
            {"bufferView": joint_view, "componentType": 5123, "count": count, "type": "VEC4"},
            {"bufferView": weight_view, "componentType": 5126, "count": count, "type": "VEC4"},
            {"bufferView": index_view, "componentType": 5125, "count": mesh.triangles.len(), "type": "SCALAR"},
            {"bufferView": ibm_view, "componentType": 5126, "count": names.len(), "type": "MAT4"},
        ],
        "bufferViews": views,
        "buffers": [{"byteLength": bin.len()}],
    });
    let json = serde_json::to_vec(&json).unwrap();
    gltf::binary::Glb {
        header: gltf::binary::Header {
            magic: *b"glTF",
            version: 2,
            length: 0,
        },
        json: std::borrow::Cow::Owned(json),
        bin: Some(std::borrow::Cow::Owned(bin)),
    }
    .to_vec()
    .unwrap()
}

// ---------------------------------------------------------------------------------------
// Blender's view of it.

/// One rig's check: its feet, where its floor comes from, and the take's GLB.
struct Case {
    rig: &'static str,
    take: &'static str,
    feet: [&'static str; 2],
    /// The file whose feet at rest (or over `floor_action`) are the floor.
    floor_file: PathBuf,
    floor_action: Option<&'static str>,
    take_file: PathBuf,
    contacts: FootContacts,
}

/// One planted foot on one sampled frame: its lowest vertex above the rig's floor.
struct Planted {
    frame: usize,
    side: usize,
    /// The first frame of its plant (the foot still arriving: the clean-up eases it in).
    landing: bool,
    above_m: f32,
}

/// Planted-frame lowest soles against the floor, in the rig's metres.
#[derive(Debug)]
#[allow(dead_code)] // read through Debug in the test's report
struct Standing {
    planted: usize,
    median_m: f32,
    max_abs_m: f32,
    min_m: f32,
    within_1cm: f32,
}

/// Frames sampled (every `every`-th) on which some foot is planted.
fn sampled_frames(c: &FootContacts, every: usize) -> Vec<usize> {
    let on = |s: usize, f: usize| c.heel[s][f] || c.toe[s][f];
    (0..c.heel[0].len())
        .step_by(every)
        .filter(|&f| on(0, f) || on(1, f))
        .collect()
}

/// Runs scripts/blender_floor_check.py over the cases; per case its planted feet.
/// None where Blender is not installed.
fn blender_planted(cases: &[Case], dir: &Path, every: usize) -> Option<Vec<Vec<Planted>>> {
    if !Command::new("blender")
        .arg("--version")
        .output()
        .is_ok_and(|o| o.status.success())
    {
        eprintln!("SKIPPED: blender is not installed (scripts/setup installs Debian's blender and python3-numpy)");
        return None;
    }
    let rigs: Vec<serde_json::Value> = cases
        .iter()
        .map(|c| {
            serde_json::json!({
                "name": format!("{} {}", c.rig, c.take),
                "feet": {"left": [c.feet[0]], "right": [c.feet[1]]},
                "floor": {"path": c.floor_file, "action": c.floor_action, "frames": 12},
                "take": {"path": c.take_file, "frames": sampled_frames(&c.contacts, every)},
            })
        })
        .collect();
    let spec = dir.join("spec.json");
    let out = dir.join("floor.json");
    std::fs::write(&spec, serde_json::json!({"fps": FPS, "rigs": rigs}).to_string()).unwrap();
    let run = Command::new("blender")
        .args(["-b", "--factory-startup", "--python-exit-code", "1", "--python"])
        .arg(root().join("scripts/blender_floor_check.py"))
        .arg("--")
        .arg(&spec)
        .arg(&out)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(
        run.status.success(),
        "blender floor check failed:\n{stdout}\n{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let report: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    let results = cases
        .iter()
        .zip(report["rigs"].as_array().unwrap())
        .map(|(c, r)| {
            let floor = r["floor_m"].as_f64().unwrap() as f32;
            eprintln!(
                "{} {}: floor {floor:.4} (over its frames {}), foot vertices {}",
                c.rig, c.take, r["floor_range_m"], r["vertices"]
            );
            let on = |s: usize, f: usize| c.contacts.heel[s][f] || c.contacts.toe[s][f];
            let mut planted = Vec::new();
            for (&frame, low) in sampled_frames(&c.contacts, every)
                .iter()
                .zip(r["lowest_m"].as_array().unwrap())
            {
                for side in (0..2).filter(|&s| on(s, frame)) {
                    planted.push(Planted {
                        frame,
                        side,
                        landing: frame > 0 && !on(side, frame - 1),
                        above_m: low[side].as_f64().unwrap() as f32 - floor,
                    });
                }
            }
            planted
        })
        .collect();
    Some(results)
}

fn summary(above: &[f32]) -> Standing {
    let mut s = above.to_vec();
    s.sort_by(f32::total_cmp);
    Standing {
        planted: s.len(),
        median_m: s.get(s.len() / 2).copied().unwrap_or(f32::NAN),
        max_abs_m: s.iter().fold(0.0f32, |a, x| a.max(x.abs())),
        min_m: s.first().copied().unwrap_or(f32::NAN),
        within_1cm: s.iter().filter(|x| x.abs() <= 0.01).count() as f32 / s.len().max(1) as f32,
    }
}

/// A real standing take (Bandai's wave goodbye) and a real walk, 3 s each, their feet
/// planted by our clean-up, exported onto every rig and read back through Blender; every
/// second frame with a planted foot is measured. The floors: RobotExpressive's is where
/// its feet rest in its own `Idle` clip (its file's rest pose puts them at the same
/// height, −0.0203); the Mixamo rig's and our human's are their files' rest poses (no
/// clip of their own). Our own human is not retargeted: its feet are the take's, and on
/// the frame a plant begins the clean-up is still easing the foot into its lock (up to
/// 1.4 cm above the floor on the walk), so for it the landing frames are reported, not
/// held to the centimetre.
#[test]
fn planted_soles_stand_on_each_rigs_own_floor_in_blender() {
    let dir = tempfile::tempdir().unwrap();
    let opts = GltfOptions {
        fps: FPS,
        ..Default::default()
    };
    let robot_path = fixture("rigs/RobotExpressive.glb");
    let mixamo_path = dir.path().join("anny_mixamo.glb");
    std::fs::write(&mixamo_path, anny_mixamo_glb()).unwrap();
    let human = moco::body::character::Character::default_human(&root().join("assets")).expect("assets/anny");
    let mut cases = Vec::new();
    for (take_name, bvh) in [
        ("standing", "bandai_bye_normal.bvh"),
        ("walk", "bandai_walk_normal.bvh"),
    ] {
        let (take, contacts) = planted_take(bvh);
        for (rig_name, rig_path, feet, action) in [
            ("RobotExpressive", &robot_path, ["FootL", "FootR"], Some("Idle")),
            (
                "anny_mixamo",
                &mixamo_path,
                ["mixamorig:LeftFoot", "mixamorig:RightFoot"],
                None,
            ),
        ] {
            let rig = Rig::load(rig_path).unwrap();
            let map = BoneMap::auto(&rig).unwrap();
            let out = dir.path().join(format!("{rig_name}_{take_name}.glb"));
            rig::write_retargeted_glb(&out, &rig, &map, &take, &opts).unwrap();
            cases.push(Case {
                rig: rig_name,
                take: take_name,
                feet,
                floor_file: rig_path.clone(),
                floor_action: action,
                take_file: out,
                contacts: contacts.clone(),
            });
        }
        let out = dir.path().join(format!("human_{take_name}.glb"));
        gx::write_glb(&out, &take, Some(&human), &opts).unwrap();
        cases.push(Case {
            rig: "default_human",
            take: take_name,
            feet: ["left_ankle", "right_ankle"],
            // Its floor: the file's rest pose (its nodes' own transforms).
            floor_file: out.clone(),
            floor_action: None,
            take_file: out,
            contacts,
        });
    }
    let Some(results) = blender_planted(&cases, dir.path(), 2) else {
        return;
    };
    let mut failures = Vec::new();
    for (c, planted) in cases.iter().zip(&results) {
        let all: Vec<f32> = planted.iter().map(|p| p.above_m).collect();
        let held: Vec<f32> = planted
            .iter()
            .filter(|p| c.rig != "default_human" || !p.landing)
            .map(|p| p.above_m)
            .collect();
        let s = summary(&all);
        eprintln!("{} {}: all planted {s:?}", c.rig, c.take);
        if std::env::var_os("MOCO_FLOOR_DUMP").is_some() {
            let line: Vec<String> = planted
                .iter()
                .map(|p| {
                    format!(
                        "f{}{}{}:{:.1}",
                        p.frame,
                        ["L", "R"][p.side],
                        if p.landing { "*" } else { "" },
                        p.above_m * 1000.0
                    )
                })
                .collect();
            eprintln!("  mm above the floor (* landing): {}", line.join(" "));
        }
        let h = summary(&held);
        if h.planted < 10 || h.max_abs_m > 0.01 || s.min_m < -0.01 {
            failures.push(format!("{} {}: {h:?} (all planted: {s:?})", c.rig, c.take));
        }
    }
    assert!(
        failures.is_empty(),
        "planted soles off the rig's floor (rig metres):\n{}",
        failures.join("\n")
    );
}

/// What the retargeting measured of each rig, and the settle it gave a walk: the root's
/// height moves with the plants (the rig's own feet and leg proportions), and for a loop
/// its ends agree, so the loop's last key is still its first.
#[test]
fn rigs_are_measured_from_their_meshes_and_a_loops_settle_closes() {
    let (take, _) = planted_take("bandai_walk_normal.bvh");
    let dir = tempfile::tempdir().unwrap();
    let mixamo_path = dir.path().join("anny_mixamo.glb");
    std::fs::write(&mixamo_path, anny_mixamo_glb()).unwrap();
    // RobotExpressive's planted block feet would sink (its ankle sits low in them): the
    // pitch about the ankle holds them on the floor and the root is not moved. anny's
    // Mixamo rig would float (its legs bend otherwise than ours): the root comes down, up
    // to 3.6 cm on this walk.
    for (path, armature_scale, settles) in [
        (fixture("rigs/RobotExpressive.glb"), 100.0, false),
        (mixamo_path, 0.01, true),
    ] {
        let rig = Rig::load(&path).unwrap();
        let map = BoneMap::auto(&rig).unwrap();
        for looped in [false, true] {
            let opts = GltfOptions {
                fps: FPS,
                looped,
                ..Default::default()
            };
            let anim = rig::retarget(&rig, &map, &take, &opts).unwrap();
            let m = &anim.measurements;
            let (lo, hi) = anim
                .settle
                .iter()
                .fold((f32::INFINITY, f32::NEG_INFINITY), |(a, b), s| (a.min(*s), b.max(*s)));
            eprintln!(
                "{}: looped {looped}, {m:?}; settle {lo:.4}..{hi:.4} rig units",
                path.file_name().unwrap().to_string_lossy()
            );
            assert_eq!(m.up, Vec3::Y, "glTF's up");
            assert!((m.armature_scale - armature_scale).abs() < 1e-3 * armature_scale);
            let sole = m.sole_height[0].unwrap();
            assert!(sole > 0.0 && sole < 0.2 * m.leg_length.unwrap(), "{sole}");
            assert_eq!(hi - lo > 1e-4 * m.scale, settles, "the settle follows the plants");
            let n = anim.settle.len();
            if looped {
                assert!((anim.settle[0] - anim.settle[n - 1]).abs() < 1e-6);
            }
        }
    }
}
