//! The last look at a GLB before it is written: every float an accessor holds is finite,
//! every index (node children, skin joints, mesh and skin accessors, JOINTS values,
//! triangle indices, animation targets, accessor → bufferView → buffer ranges) is in
//! bounds, and each node has one parent and no node is its own ancestor. A file failing
//! this is never written, so a broken export never replaces the file a user expects.
//!
//! It reads the GLB's own JSON and binary chunk (not the document we meant to write), in
//! time linear in the file: each accessor's bytes are read once, the hierarchy walked once.

use serde_json::Value;

use super::ExportError;

/// Starts the message of every error of [`check_glb`] (the fuzzer tells the export's own
/// refusals from these by it).
pub const CHECK_FAILED: &str = "the GLB about to be written failed its final check";

/// Checks the GLB `bytes` that are about to be written to `what`.
pub fn check_glb(bytes: &[u8], what: &str) -> Result<(), ExportError> {
    let fail = |m: String| ExportError::Invalid {
        path: what.to_string(),
        message: format!(
            "{CHECK_FAILED}: {m}; nothing was written (the export made a broken file from inputs its checks \
             passed: please report this with the rig or take you exported)"
        ),
    };
    let glb = gltf::binary::Glb::from_slice(bytes).map_err(|e| fail(format!("not a GLB container ({e})")))?;
    let json: Value =
        serde_json::from_slice(&glb.json).map_err(|e| fail(format!("its JSON chunk does not parse ({e})")))?;
    let bin: &[u8] = glb.bin.as_deref().unwrap_or(&[]);
    check_document(&json, bin).map_err(fail)
}

/// The elements of array `key` of `v`; none when absent.
fn arr<'a>(v: &'a Value, key: &str, of: &str) -> Result<&'a [Value], String> {
    match v.get(key) {
        None => Ok(&[]),
        Some(Value::Array(a)) => Ok(a),
        Some(_) => Err(format!("{of}: `{key}` is not an array")),
    }
}

/// A non-negative whole number field; `None` when absent.
fn uint(v: &Value, key: &str, of: &str) -> Result<Option<u64>, String> {
    match v.get(key) {
        None => Ok(None),
        Some(x) => x
            .as_u64()
            .map(Some)
            .ok_or_else(|| format!("{of}: `{key}` is {x}, not a whole number ≥ 0")),
    }
}

fn required(v: &Value, key: &str, of: &str) -> Result<u64, String> {
    uint(v, key, of)?.ok_or_else(|| format!("{of}: `{key}` is missing"))
}

/// An index field that must be below `len` (`count` names what it indexes).
fn index(v: &Value, key: &str, len: usize, count: &str, of: &str) -> Result<Option<usize>, String> {
    match uint(v, key, of)? {
        None => Ok(None),
        Some(i) if (i as usize) < len && i <= usize::MAX as u64 => Ok(Some(i as usize)),
        Some(i) => Err(format!(
            "{of}: `{key}` {i} is out of range (the file has {len} {count})"
        )),
    }
}

fn element_index(x: &Value, len: usize, count: &str, of: &str) -> Result<usize, String> {
    match x.as_u64() {
        Some(i) if (i as usize) < len => Ok(i as usize),
        _ => Err(format!("{of}: {x} is out of range (the file has {len} {count})")),
    }
}

/// Numbers a reader turns into f32 must fit one (1e39 is a finite JSON number and an
/// infinite f32).
fn f32_numbers(v: &Value, key: &str, of: &str) -> Result<(), String> {
    for x in arr(v, key, of)? {
        match x.as_f64() {
            Some(f) if f.is_finite() && f.abs() <= f32::MAX as f64 => {}
            _ => return Err(format!("{of}: `{key}` holds {x}, not a finite 32-bit float")),
        }
    }
    Ok(())
}

struct View {
    offset: usize,
    length: usize,
    stride: Option<usize>,
}

struct Accessor {
    component: u64,
    /// Components per element.
    comps: usize,
    count: usize,
    type_: String,
}

fn component_size(c: u64) -> Option<usize> {
    match c {
        5120 | 5121 => Some(1),
        5122 | 5123 => Some(2),
        5125 | 5126 => Some(4),
        _ => None,
    }
}

/// Components, and columns (1 for vectors), of an accessor type.
fn type_shape(t: &str) -> Option<(usize, usize)> {
    Some(match t {
        "SCALAR" => (1, 1),
        "VEC2" => (2, 1),
        "VEC3" => (3, 1),
        "VEC4" => (4, 1),
        "MAT2" => (4, 2),
        "MAT3" => (9, 3),
        "MAT4" => (16, 4),
        _ => return None,
    })
}

/// Byte offsets, within an element, of its components (matrix columns start on 4 bytes).
fn component_offsets(comps: usize, cols: usize, size: usize) -> (Vec<usize>, usize) {
    let rows = comps / cols;
    let col_bytes = (rows * size).div_ceil(4) * 4;
    let col_bytes = if cols == 1 { rows * size } else { col_bytes };
    let offsets = (0..comps).map(|k| (k / rows) * col_bytes + (k % rows) * size).collect();
    (offsets, cols * col_bytes)
}

fn read_component(bin: &[u8], at: usize, component: u64) -> Option<f64> {
    let b = |n: usize| bin.get(at..at + n);
    Some(match component {
        5120 => b(1)?[0] as i8 as f64,
        5121 => b(1)?[0] as f64,
        5122 => i16::from_le_bytes(b(2)?.try_into().ok()?) as f64,
        5123 => u16::from_le_bytes(b(2)?.try_into().ok()?) as f64,
        5125 => u32::from_le_bytes(b(4)?.try_into().ok()?) as f64,
        5126 => f32::from_le_bytes(b(4)?.try_into().ok()?) as f64,
        _ => return None,
    })
}

/// Checks `span` bytes from `start` of view `v` lie inside it; the absolute offset.
/// Every float component of `count` elements `stride` bytes apart from `base` is finite
/// (a float accessor's dense data and its sparse values alike).
fn finite_floats(
    bin: &[u8],
    base: usize,
    count: usize,
    stride: usize,
    offsets: &[usize],
    of: &str,
) -> Result<(), String> {
    for e in 0..count {
        for (k, &o) in offsets.iter().enumerate() {
            let x = read_component(bin, base + e * stride + o, 5126).unwrap_or(f64::NAN);
            if !x.is_finite() {
                return Err(format!("{of}: element {e}, component {k} is {x}, not a finite float"));
            }
        }
    }
    Ok(())
}

fn in_view(view: &View, start: u64, span: u64, of: &str, v: usize) -> Result<usize, String> {
    let end = start.checked_add(span);
    match end {
        Some(e) if e <= view.length as u64 => Ok(view.offset + start as usize),
        _ => Err(format!(
            "{of}: needs bytes {start}..{} of bufferView {v}, which holds {}",
            end.map_or("beyond 2⁶⁴".to_string(), |e| e.to_string()),
            view.length
        )),
    }
}

/// The checks of [`check_glb`] on a parsed document and its binary chunk; the rig loader
/// runs them on a user's rig too, so what would export broken is refused on load.
pub(crate) fn check_document(json: &Value, bin: &[u8]) -> Result<(), String> {
    let buffer_len = check_buffers(json, bin)?;
    let views = check_views(json, &buffer_len)?;
    let raw_accessors = arr(json, "accessors", "the document")?;
    let mut accessors = Vec::with_capacity(raw_accessors.len());
    for (i, a) in raw_accessors.iter().enumerate() {
        accessors.push(check_accessor(i, a, &views, bin)?);
    }
    let mut maxima = Maxima {
        raw: raw_accessors,
        accessors: &accessors,
        views: &views,
        bin,
        memo: vec![None; accessors.len()],
    };
    let nodes = arr(json, "nodes", "the document")?;
    let meshes = arr(json, "meshes", "the document")?;
    let skins = arr(json, "skins", "the document")?;
    let cameras = arr(json, "cameras", "the document")?;
    let parts = Parts {
        nodes,
        meshes,
        skins,
        cameras,
    };
    check_hierarchy(&parts)?;
    check_scenes(json, nodes.len())?;
    let joint_counts = check_skins(&parts, &accessors)?;
    check_meshes(meshes, &accessors, &mut maxima)?;
    check_skinned_joints(&parts, &joint_counts, &accessors, &mut maxima)?;
    check_animations(json, accessors.len(), nodes.len())?;
    check_images_and_textures(json, views.len())
}

/// Buffers: only buffer 0, the binary chunk, and no longer than it. Each one's length.
fn check_buffers(json: &Value, bin: &[u8]) -> Result<Vec<usize>, String> {
    let buffers = arr(json, "buffers", "the document")?;
    let mut buffer_len = Vec::with_capacity(buffers.len());
    for (i, b) in buffers.iter().enumerate() {
        let of = format!("buffer {i}");
        if let Some(uri) = b.get("uri") {
            return Err(format!(
                "{of} names the outside file {uri}; a GLB carries its data in its binary chunk"
            ));
        }
        if i > 0 {
            return Err(format!("{of} has no data: only buffer 0 can be the GLB's binary chunk"));
        }
        let len = required(b, "byteLength", &of)?;
        if len > bin.len() as u64 {
            return Err(format!(
                "{of} declares {len} bytes but the binary chunk holds {}",
                bin.len()
            ));
        }
        buffer_len.push(len as usize);
    }
    Ok(buffer_len)
}

/// Buffer views inside their buffers, of a valid stride.
fn check_views(json: &Value, buffer_len: &[usize]) -> Result<Vec<View>, String> {
    let mut views = Vec::new();
    for (i, v) in arr(json, "bufferViews", "the document")?.iter().enumerate() {
        let of = format!("bufferView {i}");
        let Some(b) = index(v, "buffer", buffer_len.len(), "buffers", &of)? else {
            return Err(format!("{of}: `buffer` is missing"));
        };
        let offset = uint(v, "byteOffset", &of)?.unwrap_or(0);
        let length = required(v, "byteLength", &of)?;
        if offset.checked_add(length).is_none_or(|e| e > buffer_len[b] as u64) {
            return Err(format!(
                "{of}: bytes {offset}..+{length} run past buffer {b} of {} bytes",
                buffer_len[b]
            ));
        }
        let stride = match uint(v, "byteStride", &of)? {
            None => None,
            Some(s) if (4..=252).contains(&s) && s % 4 == 0 => Some(s as usize),
            Some(s) => return Err(format!("{of}: `byteStride` {s} is not a multiple of 4 from 4 to 252")),
        };
        views.push(View {
            offset: offset as usize,
            length: length as usize,
            stride,
        });
    }
    Ok(views)
}

/// Accessor `i` (`a`) in its view, its floats finite, its sparse part too.
fn check_accessor(i: usize, a: &Value, views: &[View], bin: &[u8]) -> Result<Accessor, String> {
    let name = a.get("name").and_then(|n| n.as_str()).unwrap_or("");
    let of = if name.is_empty() {
        format!("accessor {i}")
    } else {
        format!("accessor {i} `{}`", name.chars().take(60).collect::<String>())
    };
    let component = required(a, "componentType", &of)?;
    let size = component_size(component).ok_or_else(|| format!("{of}: `componentType` {component} is unknown"))?;
    let type_ = a.get("type").and_then(|t| t.as_str()).unwrap_or("");
    let (comps, cols) = type_shape(type_).ok_or_else(|| format!("{of}: `type` {:?} is unknown", a.get("type")))?;
    let count = required(a, "count", &of)?;
    if count == 0 {
        return Err(format!("{of}: `count` is 0"));
    }
    f32_numbers(a, "min", &of)?;
    f32_numbers(a, "max", &of)?;
    let (offsets, elem) = component_offsets(comps, cols, size);
    if let Some(v) = index(a, "bufferView", views.len(), "bufferViews", &of)? {
        let view = &views[v];
        let stride = view.stride.unwrap_or(elem);
        if stride < elem {
            return Err(format!(
                "{of}: elements of {elem} bytes in bufferView {v} of stride {stride}"
            ));
        }
        let start = uint(a, "byteOffset", &of)?.unwrap_or(0);
        let span = (count - 1)
            .checked_mul(stride as u64)
            .and_then(|s| s.checked_add(elem as u64))
            .unwrap_or(u64::MAX);
        let base = in_view(view, start, span, &of, v)?;
        if component == 5126 {
            finite_floats(bin, base, count as usize, stride, &offsets, &of)?;
        }
    }
    if let Some(sparse) = a.get("sparse") {
        let shape = ElementShape {
            component,
            count,
            elem,
            offsets: &offsets,
        };
        check_sparse(sparse, &shape, views, bin, &of)?;
    }
    Ok(Accessor {
        component,
        comps,
        count: count as usize,
        type_: type_.to_string(),
    })
}

/// What a sparse part is checked against: its accessor's element layout and count.
struct ElementShape<'a> {
    component: u64,
    count: u64,
    /// Bytes per element.
    elem: usize,
    /// Byte offsets of the components within an element.
    offsets: &'a [usize],
}

/// A sparse accessor's indices below its count, its values in their view and finite.
fn check_sparse(sparse: &Value, shape: &ElementShape, views: &[View], bin: &[u8], of: &str) -> Result<(), String> {
    let count = shape.count;
    let n = required(sparse, "count", &format!("{of} sparse"))?;
    if n == 0 || n > count {
        return Err(format!("{of}: sparse `count` {n} for {count} elements"));
    }
    let idx = sparse.get("indices").unwrap_or(&Value::Null);
    let of_i = format!("{of} sparse indices");
    let v = index(idx, "bufferView", views.len(), "bufferViews", &of_i)?
        .ok_or_else(|| format!("{of_i}: `bufferView` is missing"))?;
    let c = required(idx, "componentType", &of_i)?;
    let isize_ = match c {
        5121 | 5123 | 5125 => component_size(c).unwrap_or(4),
        _ => return Err(format!("{of_i}: `componentType` {c} is not an unsigned integer type")),
    };
    let base = in_view(
        &views[v],
        uint(idx, "byteOffset", &of_i)?.unwrap_or(0),
        n * isize_ as u64,
        &of_i,
        v,
    )?;
    for e in 0..n as usize {
        let x = read_component(bin, base + e * isize_, c).unwrap_or(f64::INFINITY);
        if x >= count as f64 {
            return Err(format!("{of_i}: index {x} is past the accessor's {count} elements"));
        }
    }
    let val = sparse.get("values").unwrap_or(&Value::Null);
    let of_v = format!("{of} sparse values");
    let v = index(val, "bufferView", views.len(), "bufferViews", &of_v)?
        .ok_or_else(|| format!("{of_v}: `bufferView` is missing"))?;
    let base = in_view(
        &views[v],
        uint(val, "byteOffset", &of_v)?.unwrap_or(0),
        n * shape.elem as u64,
        &of_v,
        v,
    )?;
    if shape.component == 5126 {
        finite_floats(bin, base, n as usize, shape.elem, shape.offsets, &of_v)?;
    }
    Ok(())
}

/// The largest whole number each accessor holds (sparse values included), read once
/// and only for the accessors asked about (indices and JOINTS), all checked in bounds.
struct Maxima<'a> {
    raw: &'a [Value],
    accessors: &'a [Accessor],
    views: &'a [View],
    bin: &'a [u8],
    memo: Vec<Option<f64>>,
}

impl Maxima<'_> {
    fn of(&mut self, i: usize) -> f64 {
        if let Some(m) = self.memo[i] {
            return m;
        }
        let a = &self.raw[i];
        let acc = &self.accessors[i];
        let bin = self.bin;
        let size = component_size(acc.component).unwrap_or(4);
        let (offsets, elem) = component_offsets(acc.comps, type_shape(&acc.type_).map_or(1, |s| s.1), size);
        let mut m = 0.0f64;
        let mut scan = |base: usize, stride: usize, n: usize| {
            for e in 0..n {
                for &o in &offsets {
                    let x = read_component(bin, base + e * stride + o, acc.component).unwrap_or(f64::INFINITY);
                    if x.is_nan() || x > m {
                        m = if x.is_nan() { f64::INFINITY } else { x };
                    }
                }
            }
        };
        if let Some(v) = a.get("bufferView").and_then(|v| v.as_u64()) {
            let view = &self.views[v as usize];
            let off = a.get("byteOffset").and_then(|o| o.as_u64()).unwrap_or(0) as usize;
            scan(view.offset + off, view.stride.unwrap_or(elem), acc.count);
        }
        if let Some(val) = a.get("sparse").and_then(|s| s.get("values")) {
            if let Some(v) = val.get("bufferView").and_then(|v| v.as_u64()) {
                let off = val.get("byteOffset").and_then(|o| o.as_u64()).unwrap_or(0) as usize;
                let n = a["sparse"]["count"].as_u64().unwrap_or(0) as usize;
                scan(self.views[v as usize].offset + off, elem, n);
            }
        }
        self.memo[i] = Some(m);
        m
    }
}

/// The document's arrays that nodes point into.
struct Parts<'a> {
    nodes: &'a [Value],
    meshes: &'a [Value],
    skins: &'a [Value],
    cameras: &'a [Value],
}

impl Parts<'_> {
    /// A node as errors name it: its index and (up to 60 characters of) its name.
    fn node_of(&self, i: usize) -> String {
        match self.nodes[i].get("name").and_then(|s| s.as_str()) {
            Some(s) if !s.is_empty() => format!("node {i} `{}`", s.chars().take(60).collect::<String>()),
            _ => format!("node {i}"),
        }
    }
}

/// Nodes: references in range, one parent each, no cycle.
fn check_hierarchy(parts: &Parts) -> Result<(), String> {
    let nodes = parts.nodes;
    let n = nodes.len();
    let mut parent: Vec<Option<usize>> = vec![None; n];
    let mut children: Vec<Vec<usize>> = vec![Vec::new(); n];
    for (i, node) in nodes.iter().enumerate() {
        let of = parts.node_of(i);
        for key in ["translation", "rotation", "scale", "matrix", "weights"] {
            f32_numbers(node, key, &of)?;
        }
        index(node, "mesh", parts.meshes.len(), "meshes", &of)?;
        index(node, "skin", parts.skins.len(), "skins", &of)?;
        index(node, "camera", parts.cameras.len(), "cameras", &of)?;
        for c in arr(node, "children", &of)? {
            let c = element_index(c, n, "nodes", &format!("{of}: child"))?;
            if c == i {
                return Err(format!("{of} lists itself as its own child"));
            }
            if let Some(p) = parent[c] {
                return Err(format!(
                    "{} is a child of both {} and {}; a node has one parent",
                    parts.node_of(c),
                    parts.node_of(p),
                    of
                ));
            }
            parent[c] = Some(i);
            children[i].push(c);
        }
    }
    let mut order: Vec<usize> = (0..n).filter(|&i| parent[i].is_none()).collect();
    let mut k = 0;
    while k < order.len() {
        order.extend_from_slice(&children[order[k]]);
        k += 1;
    }
    if order.len() != n {
        let mut reached = vec![false; n];
        order.iter().for_each(|&i| reached[i] = true);
        let lost = reached.iter().position(|r| !r).unwrap_or(0);
        return Err(format!(
            "{} is its own ancestor (a cycle in `children`)",
            parts.node_of(lost)
        ));
    }
    Ok(())
}

/// Scenes list existing nodes; the default scene exists.
fn check_scenes(json: &Value, n_nodes: usize) -> Result<(), String> {
    for (s, scene) in arr(json, "scenes", "the document")?.iter().enumerate() {
        let of = format!("scene {s}");
        for x in arr(scene, "nodes", &of)? {
            element_index(x, n_nodes, "nodes", &format!("{of}: node"))?;
        }
    }
    index(
        json,
        "scene",
        arr(json, "scenes", "the document")?.len(),
        "scenes",
        "the document",
    )?;
    Ok(())
}

/// Skins: joints in range and once each; inverse binds of MAT4 floats, one per joint.
/// Each skin's joint count.
fn check_skins(parts: &Parts, accessors: &[Accessor]) -> Result<Vec<usize>, String> {
    let n = parts.nodes.len();
    let mut joint_counts = Vec::with_capacity(parts.skins.len());
    let mut stamp = vec![usize::MAX; n];
    for (s, skin) in parts.skins.iter().enumerate() {
        let of = format!("skin {s}");
        let joints = arr(skin, "joints", &of)?;
        if joints.is_empty() {
            return Err(format!("{of} has no joints"));
        }
        for x in joints {
            let j = element_index(x, n, "nodes", &format!("{of}: joint"))?;
            if stamp[j] == s {
                return Err(format!("{of} lists {} twice among its joints", parts.node_of(j)));
            }
            stamp[j] = s;
        }
        index(skin, "skeleton", n, "nodes", &of)?;
        if let Some(a) = index(skin, "inverseBindMatrices", accessors.len(), "accessors", &of)? {
            let acc = &accessors[a];
            if acc.type_ != "MAT4" || acc.component != 5126 || acc.count < joints.len() {
                return Err(format!(
                    "{of}: its inverseBindMatrices, accessor {a}, holds {} {} of component type {} for {} joints (it needs MAT4 floats, one per joint)",
                    acc.count,
                    acc.type_,
                    acc.component,
                    joints.len()
                ));
            }
        }
        joint_counts.push(joints.len());
    }
    Ok(joint_counts)
}

/// Meshes: accessors in range; triangle indices within the vertices.
fn check_meshes(meshes: &[Value], accessors: &[Accessor], maxima: &mut Maxima) -> Result<(), String> {
    for (m, mesh) in meshes.iter().enumerate() {
        for (p, prim) in arr(mesh, "primitives", &format!("mesh {m}"))?.iter().enumerate() {
            let of = format!("mesh {m} primitive {p}");
            let mut vertices = None;
            if let Some(attrs) = prim.get("attributes").and_then(|a| a.as_object()) {
                for (name, x) in attrs {
                    let a = element_index(x, accessors.len(), "accessors", &format!("{of}: attribute {name}"))?;
                    if name == "POSITION" {
                        vertices = Some(accessors[a].count);
                    }
                }
            }
            for t in arr(prim, "targets", &of)? {
                for (name, x) in t.as_object().into_iter().flatten() {
                    element_index(x, accessors.len(), "accessors", &format!("{of}: morph target {name}"))?;
                }
            }
            if let Some(a) = index(prim, "indices", accessors.len(), "accessors", &of)? {
                let acc = &accessors[a];
                if !matches!(acc.component, 5121 | 5123 | 5125) || acc.comps != 1 {
                    return Err(format!(
                        "{of}: its indices, accessor {a}, are not unsigned whole-number scalars"
                    ));
                }
                if let Some(v) = vertices {
                    let top = maxima.of(a);
                    if top >= v as f64 {
                        return Err(format!("{of}: its indices (accessor {a}) name vertex {top} of {v}"));
                    }
                }
            }
        }
    }
    Ok(())
}

/// Skinned nodes: every JOINTS value within the node's skin.
fn check_skinned_joints(
    parts: &Parts,
    joint_counts: &[usize],
    accessors: &[Accessor],
    maxima: &mut Maxima,
) -> Result<(), String> {
    for (i, node) in parts.nodes.iter().enumerate() {
        let (Some(m), Some(s)) = (
            node.get("mesh").and_then(|m| m.as_u64()),
            node.get("skin").and_then(|s| s.as_u64()),
        ) else {
            continue;
        };
        let count = joint_counts[s as usize];
        for (p, prim) in arr(&parts.meshes[m as usize], "primitives", "mesh")?.iter().enumerate() {
            for (name, x) in prim.get("attributes").and_then(|a| a.as_object()).into_iter().flatten() {
                if !name.starts_with("JOINTS_") {
                    continue;
                }
                let a = x.as_u64().unwrap_or(0) as usize;
                let acc = &accessors[a];
                if !matches!(acc.component, 5121 | 5123) || acc.type_ != "VEC4" {
                    return Err(format!(
                        "mesh {m} primitive {p}: its {name}, accessor {a}, is not VEC4 of unsigned bytes or shorts"
                    ));
                }
                let top = maxima.of(a);
                if top >= count as f64 {
                    return Err(format!(
                        "mesh {m} primitive {p}: its {name} (accessor {a}) names joint {top}, but {} uses skin {s} of {count} joints",
                        parts.node_of(i)
                    ));
                }
            }
        }
    }
    Ok(())
}

/// Animations: samplers and targets in range.
fn check_animations(json: &Value, n_accessors: usize, n_nodes: usize) -> Result<(), String> {
    for (a, anim) in arr(json, "animations", "the document")?.iter().enumerate() {
        let of = format!("animation {a}");
        let samplers = arr(anim, "samplers", &of)?;
        for (k, s) in samplers.iter().enumerate() {
            let of = format!("{of} sampler {k}");
            for key in ["input", "output"] {
                if index(s, key, n_accessors, "accessors", &of)?.is_none() {
                    return Err(format!("{of}: `{key}` is missing"));
                }
            }
        }
        for (k, c) in arr(anim, "channels", &of)?.iter().enumerate() {
            let of = format!("{of} channel {k}");
            if index(c, "sampler", samplers.len(), "samplers in the animation", &of)?.is_none() {
                return Err(format!("{of}: `sampler` is missing"));
            }
            if let Some(t) = c.get("target") {
                index(t, "node", n_nodes, "nodes", &of)?;
            }
        }
    }
    Ok(())
}

/// Images in their views, textures on their images.
fn check_images_and_textures(json: &Value, n_views: usize) -> Result<(), String> {
    let images = arr(json, "images", "the document")?;
    for (i, img) in images.iter().enumerate() {
        index(img, "bufferView", n_views, "bufferViews", &format!("image {i}"))?;
    }
    let samplers = arr(json, "samplers", "the document")?;
    for (t, tex) in arr(json, "textures", "the document")?.iter().enumerate() {
        let of = format!("texture {t}");
        index(tex, "source", images.len(), "images", &of)?;
        index(tex, "sampler", samplers.len(), "samplers", &of)?;
    }
    Ok(())
}
