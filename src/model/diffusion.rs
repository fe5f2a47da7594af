//! Gaussian diffusion with x0 prediction: the cosine schedule (s = 0.008), q_sample,
//! the DDPM posterior q(x_{t−1} | x_t, x̂0), MOCO's eq. 10 re-noising, DDIM-style
//! respacing to fewer steps, and classifier-free guidance.

use candle_core::{Result, Tensor};

/// A noise schedule over `T` steps (possibly respaced from a longer one).
#[derive(Clone, Debug)]
pub struct Schedule {
    /// ᾱ_t for t = 0..T (index t is the t-th noisy level; ᾱ_{−1} = 1).
    pub alphas_cumprod: Vec<f64>,
    /// For each step, the timestep of the model's training schedule it stands for.
    pub model_timesteps: Vec<u32>,
}

impl Schedule {
    /// The cosine schedule of Nichol & Dhariwal with `steps` steps.
    pub fn cosine(steps: usize) -> Schedule {
        let s = 0.008f64;
        let f = |t: f64| {
            (((t / steps as f64) + s) / (1.0 + s) * std::f64::consts::FRAC_PI_2)
                .cos()
                .powi(2)
        };
        let mut alphas_cumprod = Vec::with_capacity(steps);
        let mut prev = 1.0f64;
        for t in 0..steps {
            let beta = (1.0 - f(t as f64 + 1.0) / f(t as f64)).min(0.999);
            prev *= 1.0 - beta;
            alphas_cumprod.push(prev);
        }
        Schedule {
            alphas_cumprod,
            model_timesteps: (0..steps as u32).collect(),
        }
    }

    /// Number of steps.
    pub fn len(&self) -> usize {
        self.alphas_cumprod.len()
    }

    pub fn is_empty(&self) -> bool {
        self.alphas_cumprod.is_empty()
    }

    /// DDIM-style respacing: `steps` evenly spaced levels of this schedule, keeping
    /// their ᾱ (so the model sees the noise levels it was trained on).
    pub fn respaced(&self, steps: usize) -> Schedule {
        let n = self.len();
        let steps = steps.clamp(1, n);
        let picks: Vec<usize> = (0..steps)
            .map(|i| {
                if steps == 1 {
                    n - 1
                } else {
                    ((i as f64) * (n - 1) as f64 / (steps - 1) as f64).round() as usize
                }
            })
            .collect();
        Schedule {
            alphas_cumprod: picks.iter().map(|&i| self.alphas_cumprod[i]).collect(),
            model_timesteps: picks.iter().map(|&i| self.model_timesteps[i]).collect(),
        }
    }

    fn alpha_bar_prev(&self, t: usize) -> f64 {
        if t == 0 {
            1.0
        } else {
            self.alphas_cumprod[t - 1]
        }
    }

    /// x_t = √ᾱ_t x0 + √(1−ᾱ_t) ε, with one level per batch row (`t` per row).
    pub fn q_sample(&self, x0: &Tensor, t: &[usize], noise: &Tensor) -> Result<Tensor> {
        let a: Vec<f32> = t.iter().map(|&t| self.alphas_cumprod[t].sqrt() as f32).collect();
        let b: Vec<f32> = t
            .iter()
            .map(|&t| (1.0 - self.alphas_cumprod[t]).sqrt() as f32)
            .collect();
        let shape = [t.len(), 1, 1];
        let a = Tensor::from_vec(a, &shape[..x0.rank().min(3)], x0.device())?;
        let b = Tensor::from_vec(b, &shape[..x0.rank().min(3)], x0.device())?;
        x0.broadcast_mul(&a)?.broadcast_add(&noise.broadcast_mul(&b)?)
    }

    /// Coefficients of the DDPM posterior mean and its variance at step t:
    /// μ = c0·x̂0 + ct·x_t, σ².
    pub fn posterior(&self, t: usize) -> (f64, f64, f64) {
        let ab = self.alphas_cumprod[t];
        let ab_prev = self.alpha_bar_prev(t);
        let alpha = ab / ab_prev;
        let beta = 1.0 - alpha;
        let c0 = beta * ab_prev.sqrt() / (1.0 - ab);
        let ct = (1.0 - ab_prev) * alpha.sqrt() / (1.0 - ab);
        let var = beta * (1.0 - ab_prev) / (1.0 - ab);
        (c0, ct, var)
    }

    /// One DDPM step: x_{t−1} ~ q(x_{t−1} | x_t, x̂0).
    pub fn ddpm_step(&self, x0_hat: &Tensor, x_t: &Tensor, t: usize, noise: &Tensor) -> Result<Tensor> {
        let (c0, ct, var) = self.posterior(t);
        let mean = ((x0_hat * c0)? + (x_t * ct)?)?;
        if t == 0 {
            return Ok(mean);
        }
        mean + (noise * var.sqrt())?
    }

    /// MOCO's eq. 10: re-noise the prediction to level t−1 directly,
    /// x_{t−1} = √ᾱ_{t−1} x̂0 + √(1−ᾱ_{t−1}) ε.
    pub fn renoise_step(&self, x0_hat: &Tensor, t: usize, noise: &Tensor) -> Result<Tensor> {
        if t == 0 {
            return Ok(x0_hat.clone());
        }
        let ab_prev = self.alphas_cumprod[t - 1];
        (x0_hat * ab_prev.sqrt())? + (noise * (1.0 - ab_prev).sqrt())?
    }
}

/// Classifier-free guidance from a batch that holds the conditional rows first and
/// the unconditional rows second: G(x, ∅) + s·(G(x, c) − G(x, ∅)).
pub fn guided(pred_cond_then_uncond: &Tensor, scale: f64) -> Result<Tensor> {
    let n = pred_cond_then_uncond.dim(0)? / 2;
    let c = pred_cond_then_uncond.narrow(0, 0, n)?;
    let u = pred_cond_then_uncond.narrow(0, n, n)?;
    &u + ((&c - &u)? * scale)?
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    #[test]
    fn cosine_schedule_runs_from_clean_to_noise() {
        let s = Schedule::cosine(100);
        assert_eq!(s.len(), 100);
        assert!(s.alphas_cumprod[0] > 0.999 && s.alphas_cumprod[99] < 1e-3);
        assert!(s.alphas_cumprod.windows(2).all(|w| w[1] < w[0]));
        let r = s.respaced(10);
        assert_eq!(r.model_timesteps.first(), Some(&0));
        assert_eq!(r.model_timesteps.last(), Some(&99));
        assert_eq!(r.alphas_cumprod[9], s.alphas_cumprod[99]);
    }

    #[test]
    fn posterior_of_a_perfect_prediction_interpolates_toward_it() {
        let s = Schedule::cosine(100);
        let (c0, ct, var) = s.posterior(50);
        // Mean of q(x_{t-1}|x_t,x0) with x_t = √ᾱ_t x0 (no noise) is √ᾱ_{t-1} x0.
        let ab = s.alphas_cumprod[50];
        let mean = c0 + ct * ab.sqrt();
        assert!((mean - s.alphas_cumprod[49].sqrt()).abs() < 1e-9);
        assert!(var > 0.0);
    }

    #[test]
    fn guidance_with_scale_one_is_the_conditional_prediction() {
        let d = Device::Cpu;
        let x = Tensor::new(&[[1.0f32, 2.0], [5.0, -1.0]], &d).unwrap();
        let g = guided(&x, 1.0).unwrap().to_vec2::<f32>().unwrap();
        assert_eq!(g, vec![vec![1.0, 2.0]]);
        let g = guided(&x, 2.5).unwrap().to_vec2::<f32>().unwrap();
        assert_eq!(g, vec![vec![5.0 + 2.5 * (1.0 - 5.0), -1.0 + 2.5 * 3.0]]);
    }
}
