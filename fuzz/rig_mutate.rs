//! The structured mutator of the `rig_mutate` target: a corpus GLB is split into its
//! glTF JSON and binary chunk, one to six semantic mutations are applied (node transforms
//! set to 0, −0, NaN, ±inf, 1e30, 1e38, denormals, unnormalised or zero quaternions;
//! children lists with duplicates, self-references, cycles, two parents, out-of-range
//! indices; skins with duplicate joints, missing or wrong inverse binds; accessors,
//! buffer views and buffers with wrong counts, offsets, strides, types and ranges; meshes
//! whose JOINTS_0/WEIGHTS_0 name the wrong accessors; NaN and zero inverse bind matrices
//! and joint indices 500 or 65535 written into the binary chunk; nodes, skins and
//! animations deleted or duplicated; renames), and a valid GLB container is written
//! around the result. Deterministic for a seed, like the byte mutator.

use serde_json::{json, Value};

use super::Rng;

/// A GLB's JSON (parsed) and binary chunk; `None` when `bytes` are not a GLB whose JSON parses.
pub fn split_glb(bytes: &[u8]) -> Option<(Value, Vec<u8>)> {
    if bytes.len() < 20 || &bytes[0..4] != b"glTF" || &bytes[16..20] != b"JSON" {
        return None;
    }
    let json_len = u32::from_le_bytes(bytes[12..16].try_into().ok()?) as usize;
    let json = serde_json::from_slice(bytes.get(20..20usize.checked_add(json_len)?)?).ok()?;
    let at = 20 + json_len;
    let bin = match bytes.get(at..at + 8) {
        Some(h) if &h[4..8] == b"BIN\0" => {
            let n = u32::from_le_bytes(h[0..4].try_into().ok()?) as usize;
            bytes.get(at + 8..(at + 8).checked_add(n)?)?.to_vec()
        }
        _ => Vec::new(),
    };
    Some((json, bin))
}

/// A GLB container around JSON text and a binary chunk (both padded as GLB asks).
pub fn join_glb(json_text: &[u8], bin: &[u8]) -> Vec<u8> {
    let mut text = json_text.to_vec();
    while !text.len().is_multiple_of(4) {
        text.push(b' ');
    }
    let mut bin = bin.to_vec();
    while !bin.len().is_multiple_of(4) {
        bin.push(0);
    }
    let total = 12 + 8 + text.len() + if bin.is_empty() { 0 } else { 8 + bin.len() };
    let mut out = Vec::with_capacity(total);
    out.extend(b"glTF");
    out.extend(2u32.to_le_bytes());
    out.extend((total as u32).to_le_bytes());
    out.extend((text.len() as u32).to_le_bytes());
    out.extend(b"JSON");
    out.extend(&text);
    if !bin.is_empty() {
        out.extend((bin.len() as u32).to_le_bytes());
        out.extend(b"BIN\0");
        out.extend(&bin);
    }
    out
}

/// Strings the mutator puts where a number goes, written out as the bare tokens some
/// tools write (not JSON: the reader must refuse them by name).
const TOKENS: &[(&str, &str)] = &[
    ("\"@@NaN\"", "NaN"),
    ("\"@@inf\"", "Infinity"),
    ("\"@@-inf\"", "-Infinity"),
    ("\"@@1e400\"", "1e400"),
];

/// A mutant of the GLB `base` (`other`, another corpus GLB, is grafted from); `None`
/// when `base` is not a GLB with parseable JSON.
pub fn mutate_rig(base: &[u8], other: &[u8], rng: &mut Rng) -> Option<Vec<u8>> {
    let (mut j, mut bin) = split_glb(base)?;
    if !j.is_object() {
        return None;
    }
    let n = 1 + rng.below(6);
    for _ in 0..n {
        mutate_once(&mut j, &mut bin, other, rng);
    }
    let mut text = serde_json::to_string(&j).ok()?;
    if text.contains("\"@@") {
        for (from, to) in TOKENS {
            text = text.replace(from, to);
        }
    }
    Some(join_glb(text.as_bytes(), &bin))
}

fn mutate_once(j: &mut Value, bin: &mut Vec<u8>, other: &[u8], rng: &mut Rng) {
    match rng.below(16) {
        0..=2 => node_transform(j, rng),
        3 => children(j, rng),
        4 | 5 => skin(j, rng),
        6 => accessor(j, rng),
        7 => buffer_view(j, rng),
        8 => buffer(j, bin, rng),
        9 => mesh(j, rng),
        10 | 11 => bin_write(j, bin, rng),
        12 => delete_or_duplicate(j, rng),
        13 => rename(j, rng),
        14 => animation(j, rng),
        _ => graft(j, bin, other, rng),
    }
}

// ---------------------------------------------------------------- values

const FLOATS: &[f64] = &[
    0.0, -0.0, 1.0, -1.0, 0.5, 2.0, 1e30, -1e30, 1e38, -1e38, 3.4e38, 3.5e38, 1e39, 1e300, 1e-45, 1e-40, 1.2e-38,
    -1e-45, 1e-4, 9.9e-5, 1e4, 1.0001e4, 1e5, 1.00001e5, -1e5,
];

/// A number a tool might write where a float goes (or a non-number, now and then).
fn weird(rng: &mut Rng) -> Value {
    match rng.below(16) {
        0 => Value::from(TOKENS[rng.below(TOKENS.len())].0.trim_matches('"')),
        1 => Value::Null,
        _ => json!(FLOATS[rng.below(FLOATS.len())]),
    }
}

/// An index out of range of `n` items (or not an index at all).
fn bad_index(n: usize, rng: &mut Rng) -> Value {
    match rng.below(9) {
        0 => json!(n),
        1 => json!(n + 1),
        2 => json!(n + 1000),
        3 => json!(1u64 << 32),
        4 => json!(u64::MAX),
        5 => json!(-1),
        6 => json!(0.5),
        7 => json!("0"),
        _ => Value::Null,
    }
}

/// Mostly an index below `n`, sometimes one out of range.
fn any_index(n: usize, rng: &mut Rng) -> Value {
    if n == 0 || rng.below(5) == 0 {
        bad_index(n, rng)
    } else {
        json!(rng.below(n))
    }
}

/// A count, offset or length near `like`, or an extreme one.
fn weird_count(like: u64, rng: &mut Rng) -> Value {
    match rng.below(12) {
        0 => json!(0),
        1 => json!(1),
        2 => json!(like.saturating_sub(1)),
        3 => json!(like + 1),
        4 => json!(like * 2),
        5 => json!(1_000_000_000u64),
        6 => json!(1u64 << 32),
        7 => json!((1u64 << 32) + like),
        8 => json!(1u64 << 53),
        9 => json!(-1),
        10 => json!(4),
        _ => json!(like + 4),
    }
}

/// One of `items`, as JSON.
fn pick<T: Clone + Into<Value>>(rng: &mut Rng, items: &[T]) -> Value {
    items[rng.below(items.len())].clone().into()
}

fn arr_mut<'a>(j: &'a mut Value, key: &str) -> Option<&'a mut Vec<Value>> {
    j.get_mut(key).and_then(|a| a.as_array_mut())
}

fn len_of(j: &Value, key: &str) -> usize {
    j.get(key).and_then(|a| a.as_array()).map_or(0, |a| a.len())
}

fn as_index(v: &Value) -> Option<usize> {
    v.as_u64().map(|i| i as usize)
}

/// A node, half the time one of a skin's joints (the bones the program maps).
fn pick_node(j: &Value, rng: &mut Rng) -> Option<usize> {
    let n = len_of(j, "nodes");
    if n == 0 {
        return None;
    }
    if rng.below(2) == 0 {
        if let Some(joints) = j.pointer("/skins/0/joints").and_then(|a| a.as_array()) {
            if !joints.is_empty() {
                if let Some(i) = as_index(&joints[rng.below(joints.len())]).filter(|&i| i < n) {
                    return Some(i);
                }
            }
        }
    }
    Some(rng.below(n))
}

fn set(v: &mut Value, key: &str, x: Value) {
    if let Some(o) = v.as_object_mut() {
        o.insert(key.to_string(), x);
    }
}

fn remove(v: &mut Value, key: &str) {
    if let Some(o) = v.as_object_mut() {
        o.remove(key);
    }
}

// ---------------------------------------------------------------- mutations

fn node_transform(j: &mut Value, rng: &mut Rng) {
    let Some(i) = pick_node(j, rng) else { return };
    let node = &mut j["nodes"][i];
    let field = ["translation", "rotation", "scale", "matrix"][rng.below(4)];
    let width = if field == "matrix" {
        16
    } else if field == "rotation" {
        4
    } else {
        3
    };
    let current: Vec<f64> = node
        .get(field)
        .and_then(|a| a.as_array())
        .map(|a| a.iter().filter_map(|x| x.as_f64()).collect())
        .unwrap_or_else(|| match field {
            "rotation" => vec![0.0, 0.0, 0.0, 1.0],
            "scale" => vec![1.0; 3],
            "matrix" => vec![1., 0., 0., 0., 0., 1., 0., 0., 0., 0., 1., 0., 0., 0., 0., 1.],
            _ => vec![0.0; 3],
        });
    let mut v: Vec<Value> = current.iter().map(|&x| json!(x)).collect();
    v.resize(width, json!(0.0));
    match rng.below(9) {
        0 | 1 => {
            let k = rng.below(width);
            v[k] = weird(rng);
        }
        2 => {
            let x = weird(rng);
            v.iter_mut().for_each(|c| *c = x.clone());
        }
        3 => {
            // An unnormalised or zero quaternion.
            let k = *[0.0, 1e-7, 0.5, 0.999, 1.0005, 1.01, 2.0, 1e20, -1.0]
                .get(rng.below(9))
                .unwrap_or(&2.0);
            let r: Vec<f64> = match node.get("rotation").and_then(|a| a.as_array()) {
                Some(a) => a.iter().filter_map(|x| x.as_f64()).collect(),
                None => vec![0.0, 0.0, 0.0, 1.0],
            };
            set(node, "rotation", json!(r.iter().map(|x| x * k).collect::<Vec<f64>>()));
            return;
        }
        4 => {
            v.iter_mut().for_each(|c| *c = json!(0.0));
        }
        5 => {
            // Wrong length or type.
            let x = match rng.below(4) {
                0 => json!([1.0, 2.0]),
                1 => json!([]),
                2 => json!("x"),
                _ => {
                    v.push(json!(1.0));
                    Value::Array(v)
                }
            };
            set(node, field, x);
            return;
        }
        6 => {
            remove(node, field);
            return;
        }
        7 if field == "matrix" => {
            // A matrix beside the TRS, or a singular one.
            if rng.below(2) == 0 {
                v = (0..16).map(|_| json!(0.0)).collect();
            }
            v[15] = weird(rng);
        }
        _ => {
            let k = rng.below(width);
            let x = v[k].as_f64().unwrap_or(0.0);
            v[k] = json!(x * [10.0, -1.0, 1e10, 1e-10, 1e30][rng.below(5)]);
        }
    }
    set(node, field, Value::Array(v));
}

/// Each node's parent, by the children lists (the last listing wins).
fn parents(j: &Value) -> Vec<Option<usize>> {
    let n = len_of(j, "nodes");
    let mut p = vec![None; n];
    for (i, node) in j["nodes"].as_array().into_iter().flatten().enumerate() {
        for c in node["children"].as_array().into_iter().flatten().filter_map(as_index) {
            if c < n {
                p[c] = Some(i);
            }
        }
    }
    p
}

fn push_child(j: &mut Value, i: usize, c: Value) {
    let node = &mut j["nodes"][i];
    match node.get_mut("children").and_then(|a| a.as_array_mut()) {
        Some(a) => a.push(c),
        None => set(node, "children", json!([c])),
    }
}

fn children(j: &mut Value, rng: &mut Rng) {
    let n = len_of(j, "nodes");
    let Some(i) = pick_node(j, rng) else { return };
    match rng.below(9) {
        0 => {
            let first = j["nodes"][i]["children"].get(0).cloned();
            let c = first.unwrap_or_else(|| json!(rng.below(n)));
            push_child(j, i, c);
        }
        1 => push_child(j, i, json!(i)),
        2 => push_child(j, i, json!(rng.below(n))),
        3 => push_child(j, i, bad_index(n, rng)),
        4 => {
            // A cycle: the root of i's tree (or its parent) becomes its child.
            let p = parents(j);
            let mut top = i;
            let mut steps = 0;
            while let Some(up) = p[top] {
                top = up;
                steps += 1;
                if steps > n || rng.below(4) == 0 {
                    break;
                }
            }
            if top != i {
                push_child(j, i, json!(top));
            }
        }
        5 => remove(&mut j["nodes"][i], "children"),
        6 => {
            // Reparent: i leaves its parent for another node (maybe its own descendant).
            let p = parents(j);
            if let Some(old) = p[i] {
                if let Some(a) = j["nodes"][old]["children"].as_array_mut() {
                    a.retain(|c| as_index(c) != Some(i));
                }
            }
            let q = rng.below(n);
            push_child(j, q, json!(i));
        }
        7 => {
            let c = j["nodes"][i]["children"].as_array().map_or(0, |a| a.len());
            if c > 1 {
                let k = rng.below(c);
                j["nodes"][i]["children"][k] = bad_index(n, rng);
            } else {
                set(&mut j["nodes"][i], "children", json!([]));
            }
        }
        _ => set(
            &mut j["nodes"][i],
            "children",
            [json!("x"), json!({}), json!([[0]])][rng.below(3)].clone(),
        ),
    }
    if rng.below(8) == 0 {
        // The scene's roots too.
        if let Some(scene) = j.pointer_mut("/scenes/0") {
            let x = any_index(n, rng);
            match scene.get_mut("nodes").and_then(|a| a.as_array_mut()) {
                Some(a) => a.push(x),
                None => set(scene, "nodes", json!([x])),
            }
        }
    }
}

fn skin(j: &mut Value, rng: &mut Rng) {
    let n = len_of(j, "nodes");
    let n_acc = len_of(j, "accessors");
    let skins = len_of(j, "skins");
    if skins == 0 {
        if rng.below(2) == 0 {
            j["skins"] = json!([{ "joints": [any_index(n, rng)] }]);
        }
        return;
    }
    let s = rng.below(skins);
    let ibm = as_index(&j["skins"][s]["inverseBindMatrices"]).filter(|&a| a < n_acc);
    let skin = &mut j["skins"][s];
    let count = skin["joints"].as_array().map_or(0, |a| a.len());
    match rng.below(13) {
        0 if count > 1 => {
            let a = rng.below(count);
            let b = rng.below(count);
            skin["joints"][a] = skin["joints"][b].clone();
        }
        1 if count > 0 => {
            let a = rng.below(count);
            skin["joints"][a] = bad_index(n, rng);
        }
        2 => remove(skin, "inverseBindMatrices"),
        3 => set(skin, "inverseBindMatrices", json!(rng.below(n_acc.max(1)))),
        4 => set(skin, "inverseBindMatrices", bad_index(n_acc, rng)),
        5 | 6 => {
            let Some(a) = ibm else { return };
            let acc = &mut j["accessors"][a];
            match rng.below(3) {
                0 => set(acc, "count", weird_count(count as u64, rng)),
                1 => set(acc, "type", pick(rng, &["VEC4", "MAT3", "SCALAR", "MAT2", "MAT5"])),
                _ => set(acc, "componentType", pick(rng, &[5123, 5121, 5125, 5120, 5122, 1234])),
            }
        }
        7 => {
            let x = match rng.below(3) {
                0 => bad_index(n, rng),
                1 => json!(rng.below(n.max(1))),
                _ => {
                    remove(skin, "skeleton");
                    return;
                }
            };
            set(skin, "skeleton", x);
        }
        8 => set(skin, "joints", json!([])),
        9 if count > 0 => {
            if let Some(a) = skin["joints"].as_array_mut() {
                let k = rng.below(count);
                a.remove(k);
            }
        }
        10 => {
            if let Some(a) = skin["joints"].as_array_mut() {
                a.push(json!(rng.below(n.max(1))));
            }
        }
        11 => set(skin, "joints", json!((0..n).collect::<Vec<usize>>())),
        _ => {
            // Two joints swapped: the bind matrices no longer match their bones.
            if count > 1 {
                let (a, b) = (rng.below(count), rng.below(count));
                if let Some(arr) = skin["joints"].as_array_mut() {
                    arr.swap(a, b);
                }
            }
        }
    }
}

fn accessor(j: &mut Value, rng: &mut Rng) {
    let n = len_of(j, "accessors");
    let views = len_of(j, "bufferViews");
    if n == 0 {
        return;
    }
    let a = rng.below(n);
    let view_len = as_index(&j["accessors"][a]["bufferView"])
        .and_then(|v| j["bufferViews"][v]["byteLength"].as_u64())
        .unwrap_or(64);
    let acc = &mut j["accessors"][a];
    let count = acc["count"].as_u64().unwrap_or(1);
    match rng.below(11) {
        0 | 1 => set(acc, "count", weird_count(count, rng)),
        2 => set(acc, "byteOffset", weird_count(view_len, rng)),
        3 => match rng.below(3) {
            0 => set(acc, "bufferView", bad_index(views, rng)),
            1 => set(acc, "bufferView", json!(rng.below(views.max(1)))),
            _ => remove(acc, "bufferView"),
        },
        4 => set(
            acc,
            "componentType",
            pick(rng, &[5120, 5121, 5122, 5123, 5125, 5126, 5124, 0]),
        ),
        5 => set(
            acc,
            "type",
            pick(rng, &["SCALAR", "VEC2", "VEC3", "VEC4", "MAT2", "MAT3", "MAT4", "VEC5"]),
        ),
        6 | 7 => {
            let sc = json!(1 + rng.below(count.clamp(1, 8) as usize));
            let index_type = pick(rng, &[5121, 5123, 5125, 5126]);
            let sparse = json!({
                "count": if rng.below(4) == 0 { weird_count(count, rng) } else { sc },
                "indices": {
                    "bufferView": any_index(views, rng),
                    "componentType": index_type,
                    "byteOffset": rng.below(8) * 4,
                },
                "values": { "bufferView": any_index(views, rng), "byteOffset": rng.below(8) * 4 },
            });
            set(acc, "sparse", sparse);
            if rng.below(3) == 0 {
                remove(acc, "bufferView");
            }
        }
        8 => set(acc, "normalized", json!(true)),
        9 => {
            let x = weird(rng);
            set(acc, ["min", "max"][rng.below(2)], json!([x]));
        }
        _ => {
            let b = rng.below(n);
            let copy = j["accessors"][b].clone();
            j["accessors"][a] = copy;
        }
    }
}

fn buffer_view(j: &mut Value, rng: &mut Rng) {
    let n = len_of(j, "bufferViews");
    if n == 0 {
        return;
    }
    let buf_len = j["buffers"][0]["byteLength"].as_u64().unwrap_or(0);
    let buffers = len_of(j, "buffers");
    let v = &mut j["bufferViews"][rng.below(n)];
    let len = v["byteLength"].as_u64().unwrap_or(0);
    match rng.below(6) {
        0 => set(v, "byteOffset", weird_count(buf_len, rng)),
        1 => set(
            v,
            "byteLength",
            weird_count(len.max(buf_len * (rng.below(2) as u64)), rng),
        ),
        2 => set(
            v,
            "byteStride",
            pick(rng, &[0u64, 1, 3, 4, 8, 12, 16, 64, 252, 256, 1_000_000_000]),
        ),
        3 => set(v, "buffer", bad_index(buffers, rng)),
        4 => remove(v, ["byteLength", "buffer", "byteOffset"][rng.below(3)]),
        _ => set(v, "target", pick(rng, &[34962, 34963, 0])),
    }
}

fn buffer(j: &mut Value, bin: &mut Vec<u8>, rng: &mut Rng) {
    match rng.below(8) {
        0 => {
            if let Some(b) = j.pointer_mut("/buffers/0") {
                set(b, "uri", json!("missing.bin"));
            }
        }
        1 => {
            if let Some(b) = j.pointer_mut("/buffers/0") {
                set(b, "uri", json!("data:application/octet-stream;base64,AAAAAAAAAAA="));
            }
        }
        2 | 3 => {
            let len = bin.len() as u64;
            if let Some(b) = j.pointer_mut("/buffers/0") {
                set(b, "byteLength", weird_count(len, rng));
            }
        }
        4 => {
            let extra = if rng.below(2) == 0 {
                json!({ "byteLength": 16, "uri": "missing.bin" })
            } else {
                json!({ "byteLength": 16 })
            };
            if let Some(a) = arr_mut(j, "buffers") {
                a.push(extra);
            }
        }
        5 => remove(j, "buffers"),
        6 => {
            let keep = rng.below(bin.len() + 1);
            bin.truncate(keep);
        }
        _ => {
            let more = 4 * (1 + rng.below(64));
            bin.extend(std::iter::repeat_n(0u8, more));
        }
    }
}

fn mesh(j: &mut Value, rng: &mut Rng) {
    let n_acc = len_of(j, "accessors");
    let meshes = len_of(j, "meshes");
    let skins = len_of(j, "skins");
    let op = rng.below(10);
    if op >= 7 {
        // Which nodes carry meshes and skins.
        let Some(i) = pick_node(j, rng) else { return };
        let node = &mut j["nodes"][i];
        match op {
            7 => match rng.below(3) {
                0 => set(node, "skin", any_index(skins, rng)),
                1 => remove(node, "skin"),
                _ => set(node, "mesh", any_index(meshes, rng)),
            },
            8 => {
                set(node, "mesh", any_index(meshes, rng));
                set(node, "skin", any_index(skins, rng));
            }
            _ => remove(node, "mesh"),
        }
        return;
    }
    if meshes == 0 {
        return;
    }
    let m = rng.below(meshes);
    let prims = j["meshes"][m]["primitives"].as_array().map_or(0, |a| a.len());
    if prims == 0 {
        return;
    }
    let p = &mut j["meshes"][m]["primitives"][rng.below(prims)];
    let attr = ["JOINTS_0", "WEIGHTS_0", "POSITION", "JOINTS_1", "WEIGHTS_1", "NORMAL"][rng.below(6)];
    let Some(attrs) = p.get_mut("attributes") else { return };
    match op {
        0..=2 => set(attrs, attr, json!(rng.below(n_acc.max(1)))),
        3 => set(attrs, attr, bad_index(n_acc, rng)),
        4 => remove(attrs, attr),
        5 => set(p, "indices", any_index(n_acc, rng)),
        _ => set(p, "targets", json!([{ "POSITION": any_index(n_acc, rng) }])),
    }
}

/// The first byte and element stride of accessor `a`'s data in the binary chunk.
fn accessor_bytes(j: &Value, a: usize) -> Option<(usize, usize, usize, u64)> {
    let acc = j.get("accessors")?.get(a)?;
    let v = as_index(acc.get("bufferView")?)?;
    let view = j.get("bufferViews")?.get(v)?;
    let base = view["byteOffset"].as_u64().unwrap_or(0) + acc["byteOffset"].as_u64().unwrap_or(0);
    let comp = acc["componentType"].as_u64()?;
    let size = match comp {
        5120 | 5121 => 1,
        5122 | 5123 => 2,
        _ => 4,
    };
    let comps = match acc["type"].as_str()? {
        "SCALAR" => 1,
        "VEC2" => 2,
        "VEC3" => 3,
        "VEC4" | "MAT2" => 4,
        "MAT3" => 9,
        _ => 16,
    };
    let stride = view["byteStride"].as_u64().map_or(comps * size, |s| s as usize);
    let count = acc["count"].as_u64()?.min(1 << 20) as usize;
    Some((base as usize, stride, count, comp))
}

fn bin_write(j: &Value, bin: &mut [u8], rng: &mut Rng) {
    let attr = |name: &str| {
        j.pointer(&format!("/meshes/0/primitives/0/attributes/{name}"))
            .and_then(as_index)
    };
    let (a, what) = match rng.below(6) {
        0 | 1 => (j.pointer("/skins/0/inverseBindMatrices").and_then(as_index), "ibm"),
        2 | 3 => (attr("JOINTS_0"), "joints"),
        4 => (attr(["WEIGHTS_0", "POSITION"][rng.below(2)]), "float"),
        _ => (Some(rng.below(len_of(j, "accessors").max(1))), "any"),
    };
    let Some((base, stride, count, comp)) = a.and_then(|a| accessor_bytes(j, a)) else {
        // Somewhere in the chunk, a NaN.
        if bin.len() >= 4 {
            let i = rng.below(bin.len() / 4) * 4;
            bin[i..i + 4].copy_from_slice(&f32::NAN.to_le_bytes());
        }
        return;
    };
    let e = rng.below(count.max(1));
    let at = base + e * stride;
    let mut put = |at: usize, bytes: &[u8]| {
        if let Some(dst) = bin.get_mut(at..at + bytes.len()) {
            dst.copy_from_slice(bytes);
        }
    };
    match (what, comp) {
        ("joints", 5123) | ("any", 5123) => {
            let v = [500u16, 65535, 255, 256, 43, 44][rng.below(6)];
            put(at + 2 * rng.below(4), &v.to_le_bytes());
        }
        ("joints", 5121) | ("any", 5121) => put(at + rng.below(4), &[[255u8, 200, 43, 44][rng.below(4)]]),
        _ => {
            let v = [
                f32::NAN,
                f32::INFINITY,
                f32::NEG_INFINITY,
                0.0,
                -0.0,
                1e38,
                f32::MAX,
                1e-45,
                1e-40,
                1e30,
            ][rng.below(10)];
            if what == "ibm" && rng.below(3) == 0 {
                // A whole matrix of it.
                for k in 0..16 {
                    put(at + 4 * k, &v.to_le_bytes());
                }
            } else {
                let comps = (stride / 4).max(1);
                put(at + 4 * rng.below(comps), &v.to_le_bytes());
            }
        }
    }
}

/// Renumbers node references after node `gone` was removed (references to it dropped).
fn renumber_nodes(j: &mut Value, gone: usize) {
    let fix = |x: &Value| -> Option<Value> {
        match as_index(x) {
            Some(i) if i == gone => None,
            Some(i) if i > gone => Some(json!(i - 1)),
            _ => Some(x.clone()),
        }
    };
    let fix_list = |a: &mut Value| {
        if let Some(list) = a.as_array_mut() {
            *list = list.iter().filter_map(fix).collect();
        }
    };
    for node in arr_mut(j, "nodes").into_iter().flatten() {
        if let Some(c) = node.get_mut("children") {
            fix_list(c);
        }
    }
    for skin in arr_mut(j, "skins").into_iter().flatten() {
        if let Some(c) = skin.get_mut("joints") {
            fix_list(c);
        }
        if let Some(s) = skin.get("skeleton").cloned() {
            match fix(&s) {
                Some(x) => set(skin, "skeleton", x),
                None => remove(skin, "skeleton"),
            }
        }
    }
    for scene in arr_mut(j, "scenes").into_iter().flatten() {
        if let Some(c) = scene.get_mut("nodes") {
            fix_list(c);
        }
    }
    for anim in arr_mut(j, "animations").into_iter().flatten() {
        for ch in arr_mut(anim, "channels").into_iter().flatten() {
            if let Some(t) = ch.get_mut("target") {
                if let Some(x) = t.get("node").cloned() {
                    match fix(&x) {
                        Some(x) => set(t, "node", x),
                        None => remove(t, "node"),
                    }
                }
            }
        }
    }
}

fn delete_or_duplicate(j: &mut Value, rng: &mut Rng) {
    let key = [
        "nodes",
        "nodes",
        "skins",
        "animations",
        "accessors",
        "meshes",
        "bufferViews",
    ][rng.below(7)];
    let n = len_of(j, key);
    match rng.below(7) {
        0 if n > 0 => {
            // Deleted without renumbering: everything after it shifts.
            if let Some(a) = arr_mut(j, key) {
                a.remove(rng.below(n));
            }
        }
        1 if n > 0 => {
            if let Some(a) = arr_mut(j, key) {
                a.pop();
            }
        }
        2 | 3 if n > 0 => {
            let k = rng.below(n);
            let copy = j[key][k].clone();
            if let Some(a) = arr_mut(j, key) {
                a.push(copy);
            }
        }
        4 => {
            // A node deleted properly (a bone missing from a well-formed file).
            if let Some(i) = pick_node(j, rng) {
                if let Some(a) = arr_mut(j, "nodes") {
                    a.remove(i);
                }
                renumber_nodes(j, i);
            }
        }
        5 => remove(
            j,
            ["animations", "skins", "meshes", "scenes", "accessors", "bufferViews"][rng.below(6)],
        ),
        _ => set(j, "scene", any_index(len_of(j, "scenes"), rng)),
    }
}

/// Names the bone-map patterns match.
const BONE_NAMES: &[&str] = &[
    "Hips",
    "mixamorig:Hips",
    "Spine",
    "Spine1",
    "Head",
    "Neck",
    "LeftUpLeg",
    "RightUpLeg",
    "LeftArm",
    "RightHand",
    "thigh_l",
    "UpperArm.L",
    "UpperArmL",
    "ShoulderR",
    "FootL",
    "LowerLegR",
    "Torso",
    "Left",
    "hand_r",
];

fn rename(j: &mut Value, rng: &mut Rng) {
    let n = len_of(j, "nodes");
    let Some(i) = pick_node(j, rng) else { return };
    let name = match rng.below(10) {
        0 => json!(""),
        1 => json!("A".repeat(10_000)),
        2 => json!("Hüfte·左腕😀\u{202e}"),
        3..=5 => json!(BONE_NAMES[rng.below(BONE_NAMES.len())]),
        6 => pick(rng, &["\u{0}", "  ", "Hips ", "hips", "HIPS"]),
        7 => json!(5),
        8 => {
            // Another node's name: two bones of one name.
            let k = rng.below(n);
            let other = j["nodes"][k]["name"].clone();
            if rng.below(2) == 0 {
                let mine = j["nodes"][i]["name"].clone();
                set(&mut j["nodes"][k], "name", mine);
            }
            other
        }
        _ => {
            remove(&mut j["nodes"][i], "name");
            return;
        }
    };
    set(&mut j["nodes"][i], "name", name);
}

fn animation(j: &mut Value, rng: &mut Rng) {
    let n_acc = len_of(j, "accessors");
    let n = len_of(j, "nodes");
    if len_of(j, "animations") == 0 {
        j["animations"] = json!([{
            "samplers": [{ "input": any_index(n_acc, rng), "output": any_index(n_acc, rng) }],
            "channels": [{ "sampler": 0, "target": { "node": any_index(n, rng), "path": "rotation" } }],
        }]);
        return;
    }
    let a = &mut j["animations"][0];
    match rng.below(7) {
        0 => {
            if let Some(s) = a.pointer_mut("/samplers/0") {
                set(s, ["input", "output"][rng.below(2)], any_index(n_acc, rng));
            }
        }
        1 => {
            if let Some(s) = a.pointer_mut("/samplers/0") {
                set(
                    s,
                    "interpolation",
                    pick(rng, &["CUBICSPLINE", "STEP", "LINEAR", "bogus"]),
                );
            }
        }
        2 => {
            if let Some(t) = a.pointer_mut("/channels/0/target") {
                set(t, "node", any_index(n, rng));
            }
        }
        3 => {
            if let Some(t) = a.pointer_mut("/channels/0/target") {
                set(t, "path", pick(rng, &["weights", "scale", "translation", "bogus"]));
            }
        }
        4 => {
            if let Some(c) = a.pointer_mut("/channels/0") {
                set(c, "sampler", bad_index(1, rng));
            }
        }
        5 => set(a, "samplers", json!([])),
        _ => set(a, "channels", json!([])),
    }
}

/// Part of another corpus rig in place of this one's (parsed only here, the one
/// mutation that needs it).
fn graft(j: &mut Value, bin: &mut Vec<u8>, other: &[u8], rng: &mut Rng) {
    let Some((oj, ob)) = split_glb(other) else { return };
    if rng.below(5) == 0 {
        *bin = ob;
        return;
    }
    let key = [
        "nodes",
        "skins",
        "accessors",
        "bufferViews",
        "meshes",
        "animations",
        "buffers",
    ][rng.below(7)];
    match oj.get(key) {
        Some(x) => set(j, key, x.clone()),
        None => remove(j, key),
    }
}
