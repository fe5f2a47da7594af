//! Per-feature normalisation statistics (mean, std), stored as safetensors.

use std::collections::HashMap;
use std::path::Path;

use safetensors::tensor::{Dtype, TensorView};

use super::MotionError;

/// Smallest std used for normalising, so (nearly) constant features do not blow up
/// when another source moves them.
pub const MIN_STD: f32 = 1e-2;

/// Mean and standard deviation of each feature.
#[derive(Clone, Debug, PartialEq)]
pub struct FeatureStats {
    pub mean: Vec<f32>,
    pub std: Vec<f32>,
}

/// Running sums for [`FeatureStats`] (f64, so millions of frames stay exact enough).
#[derive(Clone, Debug)]
pub struct StatsAccumulator {
    sum: Vec<f64>,
    sum_sq: Vec<f64>,
    count: u64,
}

impl StatsAccumulator {
    pub fn new(dim: usize) -> StatsAccumulator {
        StatsAccumulator {
            sum: vec![0.0; dim],
            sum_sq: vec![0.0; dim],
            count: 0,
        }
    }

    /// Adds `frames × dim` values.
    pub fn add(&mut self, values: &[f32]) {
        let dim = self.sum.len();
        for frame in values.chunks_exact(dim) {
            for (d, &v) in frame.iter().enumerate() {
                self.sum[d] += v as f64;
                self.sum_sq[d] += (v as f64) * (v as f64);
            }
            self.count += 1;
        }
    }

    pub fn merge(&mut self, other: &StatsAccumulator) {
        for d in 0..self.sum.len() {
            self.sum[d] += other.sum[d];
            self.sum_sq[d] += other.sum_sq[d];
        }
        self.count += other.count;
    }

    pub fn count(&self) -> u64 {
        self.count
    }

    /// Stats that weigh several sources equally (mean of the sources' means; variance
    /// of the mixture), so a small source (one speech clip) is not drowned by a large one.
    pub fn balanced(sources: &[&StatsAccumulator]) -> FeatureStats {
        let sources: Vec<&&StatsAccumulator> = sources.iter().filter(|s| s.count > 0).collect();
        let dim = sources.first().map(|s| s.sum.len()).unwrap_or(0);
        let k = sources.len().max(1) as f64;
        let mut mean = vec![0.0f64; dim];
        let mut second = vec![0.0f64; dim];
        for s in &sources {
            let n = s.count as f64;
            for d in 0..dim {
                mean[d] += s.sum[d] / n / k;
                second[d] += s.sum_sq[d] / n / k;
            }
        }
        let std = (0..dim)
            .map(|d| ((second[d] - mean[d] * mean[d]).max(0.0).sqrt() as f32).max(MIN_STD))
            .collect();
        FeatureStats {
            mean: mean.into_iter().map(|m| m as f32).collect(),
            std,
        }
    }

    pub fn finish(&self) -> FeatureStats {
        let n = self.count.max(1) as f64;
        let mean: Vec<f64> = self.sum.iter().map(|s| s / n).collect();
        let std = self
            .sum_sq
            .iter()
            .zip(&mean)
            .map(|(sq, m)| ((sq / n - m * m).max(0.0).sqrt() as f32).max(MIN_STD))
            .collect();
        FeatureStats {
            mean: mean.into_iter().map(|m| m as f32).collect(),
            std,
        }
    }
}

impl FeatureStats {
    /// Normalises `frames × dim` values in place.
    pub fn normalize(&self, values: &mut [f32]) {
        let dim = self.mean.len();
        for frame in values.chunks_exact_mut(dim) {
            for d in 0..dim {
                frame[d] = (frame[d] - self.mean[d]) / self.std[d];
            }
        }
    }

    /// Undoes [`FeatureStats::normalize`] in place.
    pub fn denormalize(&self, values: &mut [f32]) {
        let dim = self.mean.len();
        for frame in values.chunks_exact_mut(dim) {
            for d in 0..dim {
                frame[d] = frame[d] * self.std[d] + self.mean[d];
            }
        }
    }

    /// Writes `{prefix}mean` and `{prefix}std` tensors of several stats into one file.
    pub fn save_many(entries: &[(&str, &FeatureStats)], path: &Path) -> Result<(), MotionError> {
        let mut bytes: Vec<(String, Vec<u8>, usize)> = Vec::new();
        for (prefix, s) in entries {
            bytes.push((format!("{prefix}mean"), f32_bytes(&s.mean), s.mean.len()));
            bytes.push((format!("{prefix}std"), f32_bytes(&s.std), s.std.len()));
        }
        let mut views = HashMap::new();
        for (name, b, n) in &bytes {
            let view = TensorView::new(Dtype::F32, vec![*n], b)
                .map_err(|e| MotionError::invalid(&path.display().to_string(), e.to_string()))?;
            views.insert(name.clone(), view);
        }
        let data = safetensors::serialize(views, None)
            .map_err(|e| MotionError::invalid(&path.display().to_string(), e.to_string()))?;
        crate::fsio::write_atomic(path, &data).map_err(|e| MotionError::invalid(&path.display().to_string(), e.message))
    }

    /// Reads the stats saved under `prefix` by [`FeatureStats::save_many`], checking
    /// that they have `dim` entries.
    pub fn load(path: &Path, prefix: &str, dim: usize) -> Result<FeatureStats, MotionError> {
        let file = path.display().to_string();
        // Two tensors of a few hundred floats; a pipe or a huge file is not stats.
        let data = crate::fsio::read_limited(path, 64 << 20).map_err(|e| MotionError::invalid(&file, e.message))?;
        let st = safetensors::SafeTensors::deserialize(&data)
            .map_err(|e| MotionError::invalid(&file, format!("not a safetensors file: {e}")))?;
        let get = |name: String| -> Result<Vec<f32>, MotionError> {
            let t = st
                .tensor(&name)
                .map_err(|_| MotionError::invalid(&file, format!("missing tensor `{name}`")))?;
            if t.dtype() != Dtype::F32 || t.shape() != [dim] {
                return Err(MotionError::invalid(
                    &file,
                    format!(
                        "tensor `{name}` is {:?} {:?}, expected F32 [{dim}]",
                        t.dtype(),
                        t.shape()
                    ),
                ));
            }
            Ok(t.data()
                .chunks_exact(4)
                .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                .collect())
        };
        Ok(FeatureStats {
            mean: get(format!("{prefix}mean"))?,
            std: get(format!("{prefix}std"))?,
        })
    }
}

pub(crate) fn f32_bytes(values: &[f32]) -> Vec<u8> {
    values.iter().flat_map(|v| v.to_le_bytes()).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stats_normalise_and_survive_a_round_trip() {
        let mut acc = StatsAccumulator::new(2);
        acc.add(&[1.0, 5.0, 3.0, 5.0]);
        let s = acc.finish();
        assert_eq!(s.mean, vec![2.0, 5.0]);
        assert_eq!(s.std, vec![1.0, MIN_STD]);
        let mut other = StatsAccumulator::new(2);
        other.add(&[10.0, 5.0]);
        let b = StatsAccumulator::balanced(&[&acc, &other]);
        // Means 2 and 10 weigh equally; the mixture's spread includes the gap.
        assert_eq!(b.mean, vec![6.0, 5.0]);
        assert!((b.std[0] - (0.5f32 * (1.0 + 4.0 * 4.0) + 0.5 * 16.0).sqrt()).abs() < 1e-5);
        let mut v = vec![3.0, 5.0];
        s.normalize(&mut v);
        assert_eq!(v, vec![1.0, 0.0]);
        s.denormalize(&mut v);
        assert_eq!(v, vec![3.0, 5.0]);
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("stats.safetensors");
        FeatureStats::save_many(&[("body_", &s)], &path).unwrap();
        assert_eq!(FeatureStats::load(&path, "body_", 2).unwrap(), s);
        let err = FeatureStats::load(&path, "body_", 3).unwrap_err().to_string();
        assert!(err.contains("expected F32 [3]"), "{err}");
    }
}
