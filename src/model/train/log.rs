//! The run's records: `loss.csv`, `train_state.json`'s progress
//! and the `loss.png` curves.

use std::path::Path;

use super::TrainArgs;
use crate::model::ModelError;

pub(super) const CSV_HEADER: &str =
    "step,minutes,lr,train_loss,val_loss,grad_norm,val_loss_null_condition,train_velocity_loss";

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

/// Opens `loss.csv`: a new run writes the header; a resumed one keeps the rows up to
/// its checkpoint (under today's header) and appends whole lines after them.
pub(super) fn open_csv(csv_path: &Path, step: usize) -> Result<crate::fsio::AppendLog, ModelError> {
    let resume_step = (step > 0).then_some(step as u64);
    crate::fsio::AppendLog::open(csv_path, CSV_HEADER, resume_step).map_err(|e| ModelError::file(csv_path, e.message))
}

/// The terminal's progress bar (hidden with `--quiet`), at `step`.
pub(super) fn progress_bar(args: &TrainArgs, step: usize) -> indicatif::ProgressBar {
    let bar = if args.quiet {
        indicatif::ProgressBar::hidden()
    } else {
        indicatif::ProgressBar::new(args.steps as u64)
    };
    bar.set_style(
        indicatif::ProgressStyle::with_template("{bar:30} {pos}/{len} steps {msg} [{elapsed_precise} < {eta_precise}]")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    bar.set_position(step as u64);
    bar
}

/// Training losses summed since the last row of `loss.csv`.
#[derive(Default)]
pub(super) struct Running {
    loss: f64,
    velocity: f64,
    n: usize,
}

impl Running {
    pub(super) fn add(&mut self, loss: f64, velocity: f64) {
        self.loss += loss;
        self.velocity += velocity;
        self.n += 1;
    }

    pub(super) fn mean_loss(&self) -> f64 {
        self.loss / self.n as f64
    }
}

/// What a row of `loss.csv` says besides the running losses.
pub(super) struct Row {
    pub(super) lr: f64,
    pub(super) grad_norm: f64,
    pub(super) val_loss: Option<f64>,
    pub(super) val_null: Option<f64>,
}

/// Appends a row (the running means, then resets them), records the training loss in
/// `state`, and with `--quiet` prints the validation rows.
pub(super) fn write_row(
    csv: &mut crate::fsio::AppendLog,
    csv_path: &Path,
    state: &mut TrainState,
    running: &mut Running,
    row: &Row,
    quiet: bool,
) -> Result<(), ModelError> {
    let train_loss = running.loss / running.n.max(1) as f64;
    let train_velocity = running.velocity / running.n.max(1) as f64;
    state.last_train = Some(train_loss);
    csv.line(&format!(
        "{},{:.3},{:.6},{:.6},{},{:.4},{},{:.6}",
        state.step,
        state.minutes,
        row.lr,
        train_loss,
        row.val_loss.map(|v| format!("{v:.6}")).unwrap_or_default(),
        row.grad_norm,
        row.val_null.map(|v| format!("{v:.6}")).unwrap_or_default(),
        train_velocity,
    ))
    .map_err(|e| ModelError::file(csv_path, e.message))?;
    if quiet && row.val_loss.is_some() {
        eprintln!(
            "step {} train {:.4} (velocity {:.4}) val {:.4} (null condition {:.4})",
            state.step,
            train_loss,
            train_velocity,
            row.val_loss.unwrap_or(f64::NAN),
            row.val_null.unwrap_or(f64::NAN)
        );
    }
    *running = Running::default();
    Ok(())
}
