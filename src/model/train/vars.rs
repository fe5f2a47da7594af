//! Named variables of a var map, set from saved tensors (training state or shipped weights).

use std::collections::HashMap;
use std::path::Path;

use candle_core::{DType, Tensor, Var};
use candle_nn::VarMap;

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
