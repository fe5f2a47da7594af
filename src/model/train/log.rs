//! The run's records: `loss.csv` (and its header upgrade), `train_state.json`'s progress
//! and the `loss.png` curves.

use std::path::Path;

use crate::model::ModelError;

pub(super) const CSV_HEADER: &str =
    "step,minutes,lr,train_loss,val_loss,grad_norm,val_loss_null_condition,train_velocity_loss";

/// Names the columns a resumed run appends that an older `loss.csv` lacks.
pub(super) fn upgrade_csv_header(csv_path: &Path) -> Result<(), ModelError> {
    let text = std::fs::read_to_string(csv_path).map_err(|e| ModelError::file(csv_path, e.to_string()))?;
    let Some((first, rest)) = text.split_once('\n') else {
        return Ok(());
    };
    if first.trim() == CSV_HEADER || !first.starts_with("step,") {
        return Ok(());
    }
    crate::fsio::write_atomic(csv_path, format!("{CSV_HEADER}\n{rest}").as_bytes())
        .map_err(|e| ModelError::file(csv_path, e.message))
}

/// Progress of a run, kept in `train_state.json`.
#[derive(serde::Serialize, serde::Deserialize, Default, Clone)]
pub(super) struct TrainState {
    pub(super) step: usize,
    pub(super) minutes: f64,
    pub(super) best_val: Option<f64>,
    pub(super) last_train: Option<f64>,
    pub(super) last_val: Option<f64>,
}

/// Redraws loss.png from loss.csv (train in blue, validation in orange, validation with
/// the null condition in grey).
pub(super) fn write_plot(csv: &Path, png: &Path) {
    let Ok(text) = std::fs::read_to_string(csv) else { return };
    let mut train = Vec::new();
    let mut val = Vec::new();
    let mut val_null = Vec::new();
    for line in text.lines().skip(1) {
        let f: Vec<&str> = line.split(',').collect();
        if f.len() < 5 {
            continue;
        }
        let step: f64 = f[0].parse().unwrap_or(0.0);
        if let Ok(t) = f[3].parse::<f64>() {
            train.push((step, t));
        }
        if let Ok(v) = f[4].parse::<f64>() {
            val.push((step, v));
        }
        if let Some(Ok(v)) = f.get(6).map(|v| v.parse::<f64>()) {
            val_null.push((step, v));
        }
    }
    let series = [
        (&train[..], [40, 90, 220]),
        (&val[..], [240, 140, 20]),
        (&val_null[..], [150, 150, 150]),
    ];
    if let Err(e) = crate::model::plot::plot_png(&series, png) {
        tracing::warn!("cannot write {}: {e}", png.display());
    }
}
