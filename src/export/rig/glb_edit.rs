//! Editing the rig's glTF JSON and binary buffer: its animations stripped (with what
//! only they used), the take's appended, so everything else survives byte for byte.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

use glam::Mat4;
use serde_json::Value;

use super::{retarget, rig_err, BoneMap, Rig, RigAnimation};
use crate::export::gltf::{key_times, write_file, GltfOptions};
use crate::export::ExportError;
use crate::motion::Motion;

/// The GLB of `rig` animated by `motion` through `map` (its own animations replaced).
pub fn retargeted_glb_bytes(
    rig: &Rig,
    map: &BoneMap,
    motion: &Motion,
    options: &GltfOptions,
) -> Result<Vec<u8>, ExportError> {
    let anim = retarget(rig, map, motion, options)?;
    check_finite(rig, &anim)?;
    let mut json = rig.json.clone();
    let mut bin = rig.bin.clone();
    strip_animations(&mut json, &mut bin);
    skinned_meshes_to_root(&mut json);
    for n in anim
        .rotations
        .iter()
        .map(|r| r.0)
        .chain(anim.translations.iter().map(|t| t.0))
    {
        trs_instead_of_matrix(&mut json, n);
    }
    append_animation(&mut json, &mut bin, &anim, options);
    // Serialised as read (not through gltf-json's types), so extras and extensions survive.
    let text =
        serde_json::to_vec(&json).map_err(|e| rig_err(&rig.path, format!("cannot serialise the glTF JSON: {e}")))?;
    let bytes = crate::export::gltf::glb_from_json(text, bin, &rig.path)?;
    // What a reader sees must be valid glTF.
    gltf::Gltf::from_slice(&bytes)
        .map_err(|e| rig_err(&rig.path, format!("the animated rig is not valid glTF: {e}")))?;
    Ok(bytes)
}

/// Writes `rig` animated by `motion` as a GLB.
pub fn write_retargeted_glb(
    path: &Path,
    rig: &Rig,
    map: &BoneMap,
    motion: &Motion,
    options: &GltfOptions,
) -> Result<(), ExportError> {
    let bytes = retargeted_glb_bytes(rig, map, motion, options)?;
    write_file(path, &bytes)
}

fn as_index(v: &Value) -> Option<usize> {
    v.as_u64().map(|i| i as usize)
}

/// The elements of array `key` of an object (none when it is absent: indexing a
/// `Value` mutably would insert a `null` there).
fn items_mut<'a>(v: &'a mut Value, key: &str) -> std::slice::IterMut<'a, Value> {
    match v.get_mut(key).and_then(|a| a.as_array_mut()) {
        Some(a) => a.iter_mut(),
        None => [].iter_mut(),
    }
}

/// Accessor indices used by meshes, skins and instancing (everything but animations).
fn accessors_in_use(json: &Value) -> BTreeSet<usize> {
    let mut used = BTreeSet::new();
    let add_map = |m: &Value, used: &mut BTreeSet<usize>| {
        if let Some(o) = m.as_object() {
            used.extend(o.values().filter_map(as_index));
        }
    };
    for mesh in json["meshes"].as_array().into_iter().flatten() {
        for p in mesh["primitives"].as_array().into_iter().flatten() {
            add_map(&p["attributes"], &mut used);
            used.extend(as_index(&p["indices"]));
            for t in p["targets"].as_array().into_iter().flatten() {
                add_map(t, &mut used);
            }
        }
    }
    for s in json["skins"].as_array().into_iter().flatten() {
        used.extend(as_index(&s["inverseBindMatrices"]));
    }
    for n in json["nodes"].as_array().into_iter().flatten() {
        add_map(&n["extensions"]["EXT_mesh_gpu_instancing"]["attributes"], &mut used);
    }
    used
}

/// Extensions whose accessor references [`accessors_in_use`] knows (or that have none).
fn extension_is_understood(name: &str) -> bool {
    name.starts_with("KHR_materials_")
        || name.starts_with("KHR_texture_")
        || name.starts_with("EXT_texture_")
        || [
            "KHR_mesh_quantization",
            "KHR_lights_punctual",
            "KHR_draco_mesh_compression",
            "EXT_mesh_gpu_instancing",
        ]
        .contains(&name)
}

/// Renumbers every `"bufferView": n` in the document.
fn remap_buffer_views(v: &mut Value, map: &BTreeMap<usize, usize>) {
    match v {
        Value::Object(o) => {
            for (k, x) in o.iter_mut() {
                if k == "bufferView" {
                    if let Some(new) = as_index(x).and_then(|i| map.get(&i)) {
                        *x = Value::from(*new);
                    }
                } else {
                    remap_buffer_views(x, map);
                }
            }
        }
        Value::Array(a) => a.iter_mut().for_each(|x| remap_buffer_views(x, map)),
        _ => {}
    }
}

/// Drops the rig's animations and, when every extension it uses is understood, the
/// accessors, buffer views and bytes only they used.
fn strip_animations(json: &mut Value, bin: &mut Vec<u8>) {
    let Some(anims) = json.as_object_mut().and_then(|o| o.remove("animations")) else {
        return;
    };
    let understood = json["extensionsUsed"]
        .as_array()
        .into_iter()
        .flatten()
        .all(|e| e.as_str().is_some_and(extension_is_understood));
    if !understood {
        return;
    }
    let mut candidates = BTreeSet::new();
    for a in anims.as_array().into_iter().flatten() {
        for s in a["samplers"].as_array().into_iter().flatten() {
            candidates.extend(as_index(&s["input"]));
            candidates.extend(as_index(&s["output"]));
        }
    }
    let in_use = accessors_in_use(json);
    let removed: BTreeSet<usize> = candidates.difference(&in_use).copied().collect();
    let accessors = json["accessors"].as_array().cloned().unwrap_or_default();
    let mut accessor_map = BTreeMap::new();
    let mut kept_accessors = Vec::new();
    for (i, a) in accessors.into_iter().enumerate() {
        if !removed.contains(&i) {
            accessor_map.insert(i, kept_accessors.len());
            kept_accessors.push(a);
        }
    }
    // Views still referenced by anything left (accessors, images, extensions).
    json["accessors"] = Value::Array(kept_accessors);
    let mut referenced = BTreeSet::new();
    fn collect(v: &Value, out: &mut BTreeSet<usize>) {
        match v {
            Value::Object(o) => {
                for (k, x) in o {
                    if k == "bufferView" {
                        out.extend(as_index(x));
                    } else {
                        collect(x, out);
                    }
                }
            }
            Value::Array(a) => a.iter().for_each(|x| collect(x, out)),
            _ => {}
        }
    }
    collect(json, &mut referenced);
    let views = json["bufferViews"].as_array().cloned().unwrap_or_default();
    let mut view_map = BTreeMap::new();
    let mut kept_views = Vec::new();
    let mut new_bin = Vec::with_capacity(bin.len());
    for (i, mut v) in views.into_iter().enumerate() {
        if !referenced.contains(&i) {
            continue;
        }
        if as_index(&v["buffer"]) == Some(0) {
            let off = as_index(&v["byteOffset"]).unwrap_or(0);
            let len = as_index(&v["byteLength"]).unwrap_or(0);
            let Some(bytes) = bin.get(off..off + len) else {
                // A view past the buffer: leave everything as it was.
                return;
            };
            while !new_bin.len().is_multiple_of(4) {
                new_bin.push(0);
            }
            v["byteOffset"] = Value::from(new_bin.len());
            new_bin.extend_from_slice(bytes);
        }
        view_map.insert(i, kept_views.len());
        kept_views.push(v);
    }
    json["bufferViews"] = Value::Array(kept_views);
    remap_buffer_views(json, &view_map);
    // Accessor references of meshes, skins and instancing.
    let remap = |x: &mut Value| {
        if let Some(new) = as_index(x).and_then(|i| accessor_map.get(&i)) {
            *x = Value::from(*new);
        }
    };
    let remap_map = |m: &mut Value| {
        if let Some(o) = m.as_object_mut() {
            o.values_mut().for_each(remap);
        }
    };
    for mesh in items_mut(json, "meshes") {
        for p in items_mut(mesh, "primitives") {
            if let Some(a) = p.get_mut("attributes") {
                remap_map(a);
            }
            if let Some(i) = p.get_mut("indices") {
                remap(i);
            }
            for t in items_mut(p, "targets") {
                remap_map(t);
            }
        }
    }
    for s in items_mut(json, "skins") {
        if let Some(i) = s.get_mut("inverseBindMatrices") {
            remap(i);
        }
    }
    for n in items_mut(json, "nodes") {
        if let Some(a) = n.pointer_mut("/extensions/EXT_mesh_gpu_instancing/attributes") {
            remap_map(a);
        }
    }
    *bin = new_bin;
    if let Some(b) = json.pointer_mut("/buffers/0") {
        b["byteLength"] = Value::from(bin.len());
    }
}

/// glTF ignores the transforms above a skinned mesh, so a childless skinned-mesh node
/// under other nodes (which the validator warns about) moves to the scene root, and its
/// own ignored transform goes: nothing changes on screen.
fn skinned_meshes_to_root(json: &mut Value) {
    let count = json["nodes"].as_array().map(|a| a.len()).unwrap_or(0);
    let mut parent = vec![None; count];
    for (i, n) in json["nodes"].as_array().into_iter().flatten().enumerate() {
        for c in n["children"].as_array().into_iter().flatten().filter_map(as_index) {
            if c < count {
                parent[c] = Some(i);
            }
        }
    }
    let top = |mut n: usize| {
        while let Some(p) = parent[n] {
            n = p;
        }
        n
    };
    // Childless nodes are nobody's ancestors, so moving them leaves `parent` right for the rest.
    for i in 0..count {
        let node = &json["nodes"][i];
        let childless = node["children"].as_array().is_none_or(|c| c.is_empty());
        let Some(p) = parent[i] else { continue };
        if node.get("skin").is_none() || node.get("mesh").is_none() || !childless {
            continue;
        }
        let root_of = top(i);
        if let Some(ch) = json["nodes"][p]["children"].as_array_mut() {
            ch.retain(|c| as_index(c) != Some(i));
            if ch.is_empty() {
                if let Some(o) = json["nodes"][p].as_object_mut() {
                    o.remove("children");
                }
            }
        }
        if let Some(o) = json["nodes"][i].as_object_mut() {
            for k in ["translation", "rotation", "scale", "matrix"] {
                o.remove(k);
            }
        }
        for scene in items_mut(json, "scenes") {
            if let Some(nodes) = scene.get_mut("nodes").and_then(|n| n.as_array_mut()) {
                if nodes.iter().any(|n| as_index(n) == Some(root_of)) {
                    nodes.push(Value::from(i));
                }
            }
        }
    }
}

/// Animated nodes may not carry a matrix: replace it by the TRS it holds.
fn trs_instead_of_matrix(json: &mut Value, n: usize) {
    let node = &mut json["nodes"][n];
    let Some(m) = node.get("matrix").and_then(|m| m.as_array()).cloned() else {
        return;
    };
    let cols: Vec<f32> = m.iter().filter_map(|x| x.as_f64()).map(|x| x as f32).collect();
    if cols.len() != 16 {
        return;
    }
    let (s, r, t) = Mat4::from_cols_slice(&cols).to_scale_rotation_translation();
    if let Some(o) = node.as_object_mut() {
        o.remove("matrix");
        o.insert("translation".into(), serde_json::json!(t.to_array()));
        o.insert("rotation".into(), serde_json::json!(r.normalize().to_array()));
        o.insert("scale".into(), serde_json::json!(s.to_array()));
    }
}

/// Appends the take's keys to the buffer and one animation to the document.
fn append_animation(json: &mut Value, bin: &mut Vec<u8>, anim: &RigAnimation, options: &GltfOptions) {
    if json
        .get("buffers")
        .and_then(|b| b.as_array())
        .is_none_or(|b| b.is_empty())
    {
        json["buffers"] = serde_json::json!([{ "byteLength": 0 }]);
    }
    if json.get("bufferViews").is_none() {
        json["bufferViews"] = serde_json::json!([]);
    }
    if json.get("accessors").is_none() {
        json["accessors"] = serde_json::json!([]);
    }
    let mut add = |json: &mut Value, values: &[f32], type_: &str, width: usize, bounds: bool| -> usize {
        while !bin.len().is_multiple_of(4) {
            bin.push(0);
        }
        let offset = bin.len();
        bin.extend(values.iter().flat_map(|v| v.to_le_bytes()));
        let views = json["bufferViews"].as_array_mut().map(|v| {
            v.push(serde_json::json!({ "buffer": 0, "byteOffset": offset, "byteLength": values.len() * 4 }));
            v.len() - 1
        });
        let mut acc = serde_json::json!({
            "bufferView": views.unwrap_or(0),
            "componentType": 5126,
            "count": values.len() / width,
            "type": type_,
        });
        if bounds {
            let lo = values.iter().copied().fold(f32::INFINITY, f32::min);
            let hi = values.iter().copied().fold(f32::NEG_INFINITY, f32::max);
            acc["min"] = serde_json::json!([lo]);
            acc["max"] = serde_json::json!([hi]);
        }
        let accessors = json["accessors"].as_array_mut().map(|a| {
            a.push(acc);
            a.len() - 1
        });
        accessors.unwrap_or(0)
    };
    let frames = anim.translations.first().map(|t| t.1.len()).unwrap_or(0);
    let input = add(json, &key_times(frames, anim.fps), "SCALAR", 1, true);
    let mut samplers = Vec::new();
    let mut channels = Vec::new();
    for (node, track) in &anim.rotations {
        let v: Vec<f32> = track.iter().flat_map(|q| q.to_array()).collect();
        let out = add(json, &v, "VEC4", 4, false);
        channels.push(serde_json::json!({ "sampler": samplers.len(), "target": { "node": node, "path": "rotation" } }));
        samplers.push(serde_json::json!({ "input": input, "output": out, "interpolation": "LINEAR" }));
    }
    for (node, track) in &anim.translations {
        let v: Vec<f32> = track.iter().flat_map(|t| t.to_array()).collect();
        let out = add(json, &v, "VEC3", 3, false);
        channels
            .push(serde_json::json!({ "sampler": samplers.len(), "target": { "node": node, "path": "translation" } }));
        samplers.push(serde_json::json!({ "input": input, "output": out, "interpolation": "LINEAR" }));
    }
    while !bin.len().is_multiple_of(4) {
        bin.push(0);
    }
    json["buffers"][0]["byteLength"] = Value::from(bin.len());
    json["animations"] = serde_json::json!([{
        "name": options.clip_name(),
        "channels": channels,
        "samplers": samplers,
        "extras": options.clip_extras(),
    }]);
}

/// The animation about to be written holds only finite numbers: a rig that passed its
/// checks but still drives a bone to infinity is refused before anything is written.
fn check_finite(rig: &Rig, anim: &RigAnimation) -> Result<(), ExportError> {
    let bad = |node: usize, frame: usize, what: &str| {
        rig_err(
            &rig.path,
            format!(
                "the retargeted {what} of node {node} `{}` is not finite at frame {frame}; nothing was written (check that bone's scale and rest pose)",
                rig.nodes.get(node).map_or("", |n| n.name.as_str())
            ),
        )
    };
    for (node, track) in &anim.rotations {
        if let Some(f) = track.iter().position(|q| !q.is_finite()) {
            return Err(bad(*node, f, "rotation"));
        }
    }
    for (node, track) in &anim.translations {
        if let Some(f) = track.iter().position(|t| !t.is_finite()) {
            return Err(bad(*node, f, "translation"));
        }
    }
    Ok(())
}
