//! AdamW with global-norm gradient clipping and a state that can be saved and resumed
//! (candle-nn's optimiser keeps its moments private, so resuming needs our own).

use candle_core::backprop::GradStore;
use candle_core::{Result, Tensor, Var};

/// AdamW over named variables.
pub struct AdamW {
    pub names: Vec<String>,
    vars: Vec<Var>,
    m: Vec<Tensor>,
    v: Vec<Tensor>,
    pub step: usize,
    pub beta1: f64,
    pub beta2: f64,
    pub eps: f64,
    pub weight_decay: f64,
}

impl AdamW {
    /// `vars` sorted by name, so the state lines up across runs.
    pub fn new(mut vars: Vec<(String, Var)>, weight_decay: f64) -> Result<AdamW> {
        vars.sort_by(|a, b| a.0.cmp(&b.0));
        let m = vars
            .iter()
            .map(|(_, v)| v.as_tensor().zeros_like())
            .collect::<Result<_>>()?;
        let v2 = vars
            .iter()
            .map(|(_, v)| v.as_tensor().zeros_like())
            .collect::<Result<_>>()?;
        Ok(AdamW {
            names: vars.iter().map(|(n, _)| n.clone()).collect(),
            vars: vars.into_iter().map(|(_, v)| v).collect(),
            m,
            v: v2,
            step: 0,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
            weight_decay,
        })
    }

    /// One update with learning rate `lr`, clipping the global gradient norm to
    /// `max_norm`; returns the norm before clipping.
    pub fn step(&mut self, grads: &GradStore, lr: f64, max_norm: f64) -> Result<f64> {
        let mut sq = 0.0f64;
        for var in &self.vars {
            if let Some(g) = grads.get(var.as_tensor()) {
                sq += g.sqr()?.sum_all()?.to_scalar::<f32>()? as f64;
            }
        }
        let norm = sq.sqrt();
        let scale = if norm > max_norm { max_norm / norm } else { 1.0 };
        self.step += 1;
        let (b1, b2) = (self.beta1, self.beta2);
        let c1 = 1.0 - b1.powi(self.step as i32);
        let c2 = 1.0 - b2.powi(self.step as i32);
        for i in 0..self.vars.len() {
            let Some(g) = grads.get(self.vars[i].as_tensor()) else {
                continue;
            };
            let g = (g * scale)?;
            // Detached: otherwise each moment keeps the op graph of all earlier steps alive.
            self.m[i] = ((&self.m[i] * b1)? + (&g * (1.0 - b1))?)?.detach();
            self.v[i] = ((&self.v[i] * b2)? + (g.sqr()? * (1.0 - b2))?)?.detach();
            let w = self.vars[i].as_tensor();
            let update = ((&self.m[i] / c1)? / ((&self.v[i] / c2)?.sqrt()? + self.eps)?)?;
            let new_w = (w - ((update + (w * self.weight_decay)?)? * lr)?)?.detach();
            self.vars[i].set(&new_w)?;
        }
        Ok(norm)
    }

    /// The moments as named tensors (`m.NAME`, `v.NAME`).
    pub fn state(&self) -> Vec<(String, Tensor)> {
        let mut out = Vec::new();
        for (i, n) in self.names.iter().enumerate() {
            out.push((format!("m.{n}"), self.m[i].clone()));
            out.push((format!("v.{n}"), self.v[i].clone()));
        }
        out
    }

    /// Restores moments saved by [`AdamW::state`]; missing or mis-shaped ones are errors.
    /// Parameters for which `fresh` is true may be absent (added since the state was
    /// saved); they keep zero moments.
    pub fn load_state(
        &mut self,
        tensors: &std::collections::HashMap<String, Tensor>,
        step: usize,
        fresh: &dyn Fn(&str) -> bool,
    ) -> Result<()> {
        for (i, n) in self.names.iter().enumerate() {
            for (prefix, slot) in [("m", &mut self.m[i]), ("v", &mut self.v[i])] {
                let key = format!("{prefix}.{n}");
                let Some(t) = tensors.get(&key) else {
                    if fresh(n) {
                        continue;
                    }
                    return Err(candle_core::Error::Msg(format!("optimizer state lacks `{key}`")));
                };
                if t.dims() != slot.dims() {
                    return Err(candle_core::Error::Msg(format!(
                        "optimizer state `{key}` has shape {:?}, expected {:?}",
                        t.dims(),
                        slot.dims()
                    )));
                }
                *slot = t.clone();
            }
        }
        self.step = step;
        Ok(())
    }
}
