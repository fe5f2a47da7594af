//! One training shard written as safetensors (read back by `motion::dataset::Shard`).

use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use safetensors::tensor::{Dtype, TensorView};

use super::args::BuildArgs;
use super::clips::Processed;
use crate::motion::dataset::{sorted_header, window_starts, AUDIO_RATE, SAMPLES_PER_FRAME};
use crate::motion::features::{BODY_DIM, DETAIL_DIM, FEATURE_FPS, FEATURE_LAYOUT_VERSION};
use crate::motion::stats::f32_bytes;
use crate::motion::MotionError;

/// Writes one shard; returns its window count and windows per label.
pub(super) fn write_shard(
    path: &Path,
    clips: &[&Processed],
    args: &BuildArgs,
) -> Result<(usize, BTreeMap<String, usize>), MotionError> {
    let file = path.display().to_string();
    let mut body = Vec::new();
    let mut details = Vec::new();
    let mut traj = Vec::new();
    let mut audio = Vec::new();
    let has_details = clips.iter().all(|c| c.details.is_some());
    let has_audio = clips.iter().all(|c| c.audio.is_some());
    let mut windows: Vec<i32> = Vec::new();
    let mut infos = Vec::new();
    let mut per_label: BTreeMap<String, usize> = BTreeMap::new();
    let mut offset = 0usize;
    for (ci, c) in clips.iter().enumerate() {
        let mut info = c.info.clone();
        info.frame_offset = offset;
        body.extend_from_slice(&c.body);
        traj.extend_from_slice(&c.trajectory);
        if has_details {
            details.extend_from_slice(c.details.as_deref().unwrap_or(&[]));
        }
        if has_audio {
            audio.extend_from_slice(c.audio.as_deref().unwrap_or(&[]));
        }
        for (s, len) in window_starts(info.frames, args.window_frames, args.stride_frames) {
            windows.extend([(offset + s) as i32, len as i32, ci as i32]);
            *per_label.entry(info.label.clone()).or_default() += 1;
        }
        offset += info.frames;
        infos.push(info);
    }
    let n_windows = windows.len() / 3;
    let windows_bytes: Vec<u8> = windows.iter().flat_map(|v| v.to_le_bytes()).collect();
    let body_bytes = f32_bytes(&body);
    let traj_bytes = f32_bytes(&traj);
    let detail_bytes = f32_bytes(&details);
    let audio_bytes = f32_bytes(&audio);
    let bad = |e: safetensors::SafeTensorError| MotionError::invalid(&file, e.to_string());
    let mut views: Vec<(String, TensorView)> = vec![
        (
            "body".into(),
            TensorView::new(Dtype::F32, vec![offset, BODY_DIM], &body_bytes).map_err(bad)?,
        ),
        (
            "trajectory".into(),
            TensorView::new(Dtype::F32, vec![offset, 3], &traj_bytes).map_err(bad)?,
        ),
        (
            "windows".into(),
            TensorView::new(Dtype::I32, vec![n_windows, 3], &windows_bytes).map_err(bad)?,
        ),
    ];
    if has_details {
        views.push((
            "details".into(),
            TensorView::new(Dtype::F32, vec![offset, DETAIL_DIM], &detail_bytes).map_err(bad)?,
        ));
    }
    if has_audio {
        views.push((
            "audio".into(),
            TensorView::new(Dtype::F32, vec![offset * SAMPLES_PER_FRAME], &audio_bytes).map_err(bad)?,
        ));
    }
    let mut meta = HashMap::new();
    meta.insert("layout_version".to_string(), FEATURE_LAYOUT_VERSION.to_string());
    meta.insert("fps".to_string(), FEATURE_FPS.to_string());
    meta.insert("window_frames".to_string(), args.window_frames.to_string());
    meta.insert("audio_rate".to_string(), AUDIO_RATE.to_string());
    meta.insert(
        "clips".to_string(),
        serde_json::to_string(&infos).map_err(|e| MotionError::invalid(&file, e.to_string()))?,
    );
    let data = sorted_header(safetensors::serialize(views, Some(meta)).map_err(bad)?)
        .ok_or_else(|| MotionError::invalid(&file, "safetensors wrote a header it cannot read back"))?;
    crate::fsio::write_atomic(path, &data).map_err(|e| MotionError::invalid(&path.display().to_string(), e.message))?;
    Ok((n_windows, per_label))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_shard_header_is_written_in_one_order_and_still_reads() {
        let bytes: Vec<u8> = [1f32, 2.0, 3.0].iter().flat_map(|v| v.to_le_bytes()).collect();
        let write = || {
            let view = TensorView::new(Dtype::F32, vec![3], &bytes).unwrap();
            let meta: HashMap<String, String> = (0..12).map(|i| (format!("key{i}"), format!("\"v{i}\" é"))).collect();
            sorted_header(safetensors::serialize(vec![("x".to_string(), view)], Some(meta)).unwrap()).unwrap()
        };
        let first = write();
        // HashMaps of one process draw one seed each: several tries see other orders.
        for _ in 0..8 {
            assert_eq!(write(), first);
        }
        let (_, meta) = safetensors::SafeTensors::read_metadata(&first).unwrap();
        let m = meta.metadata().as_ref().unwrap();
        assert_eq!(m.get("key3").map(String::as_str), Some("\"v3\" é"));
        let st = safetensors::SafeTensors::deserialize(&first).unwrap();
        assert_eq!(st.tensor("x").unwrap().data(), &bytes[..]);
        assert!(sorted_header(vec![1, 2, 3]).is_none());
    }
}
