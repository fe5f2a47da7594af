//! Named variables of a var map, set from saved tensors (training state or shipped weights).

use std::collections::HashMap;
use std::path::Path;

use candle_core::{DType, Device, Tensor, Var};
use candle_nn::VarMap;

use super::log::TrainState;
use super::TrainArgs;
use crate::model::checkpoint::CheckpointMeta;
use crate::model::optim::AdamW;
use crate::model::ModelError;

/// The variables of a var map with their names.
pub(crate) fn named_vars(varmap: &VarMap) -> Result<Vec<(String, Var)>, ModelError> {
    Ok(varmap
        .data()
        .lock()
        .map_err(|_| ModelError::Invalid("var map poisoned".into()))?
        .iter()
        .map(|(k, v)| (k.clone(), v.clone()))
        .collect())
}

/// Sets each variable from tensor `{prefix}{name}` of `tensors` (read from `file`, a
/// training state or shipped weights); only names for which `fresh` holds may be absent.
pub(crate) fn set_vars(
    named: &[(String, Var)],
    tensors: &HashMap<String, Tensor>,
    file: &Path,
    prefix: &str,
    fresh: &dyn Fn(&str) -> bool,
) -> Result<(), ModelError> {
    for (name, var) in named {
        let key = format!("{prefix}{name}");
        let Some(w) = tensors.get(&key) else {
            if fresh(name) {
                continue;
            }
            return Err(ModelError::file(file, format!("lacks `{key}`")));
        };
        var.set(&w.to_dtype(DType::F32)?)
            .map_err(|e| ModelError::file(file, format!("`{key}`: {e}")))?;
    }
    Ok(())
}

/// Restores a run from `out`: its training state (weights, EMA, optimiser) when
/// `state_path` exists, else the shipped EMA weights of `resumed` with a fresh optimiser,
/// else nothing (a new run). Returns the progress to continue from.
pub(super) fn resume(
    args: &TrainArgs,
    resumed: Option<&CheckpointMeta>,
    named: &[(String, Var)],
    ema: &mut HashMap<String, Tensor>,
    opt: &mut AdamW,
    state_path: &Path,
    dev: &Device,
) -> Result<TrainState, ModelError> {
    let mut state = TrainState::default();
    // Tensors a resumed run may lack: the modulation path `--film` has just added.
    let newly_added = |name: &str| args.film && name.starts_with("film.");
    if state_path.exists() {
        let t =
            candle_core::safetensors::load(state_path, dev).map_err(|e| ModelError::file(state_path, e.to_string()))?;
        state = serde_json::from_str(&std::fs::read_to_string(args.out.join("train_state.json")).unwrap_or_default())
            .unwrap_or_default();
        set_vars(named, &t, state_path, "w.", &newly_added)?;
        for (name, _) in named {
            if let Some(e) = t.get(&format!("ema.{name}")) {
                ema.insert(name.clone(), e.clone());
            }
        }
        opt.load_state(&t, state.step, &newly_added)
            .map_err(|e| ModelError::file(state_path, e.to_string()))?;
    } else if let (Some(meta), true) = (resumed, args.out.join("model.safetensors").exists()) {
        // Only the shipped (EMA) weights are here, e.g. from a clean clone: continue from
        // them with a fresh optimiser.
        let path = args.out.join("model.safetensors");
        let t = candle_core::safetensors::load(&path, dev).map_err(|e| ModelError::file(&path, e.to_string()))?;
        set_vars(named, &t, &path, "", &newly_added)?;
        for (name, var) in named {
            if t.contains_key(name) {
                ema.insert(name.clone(), var.as_tensor().copy()?);
            }
        }
        state.step = meta.trained_steps;
        state.minutes = meta.trained_minutes;
        // Fresh moments need fresh bias correction: counting from the run's step would
        // scale the first updates by up to 1/sqrt(1 - beta2) (about 3x).
        opt.step = 0;
    }
    Ok(state)
}
