//! Gaussian diffusion with x0 prediction: the cosine schedule (s = 0.008), q_sample,
//! the DDPM posterior q(x_{t−1} | x_t, x̂0), MOCO's eq. 10 re-noising, DDIM-style
//! respacing to fewer steps, DPM-Solver++(2M) for few-step sampling, and
//! classifier-free guidance.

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

    /// Levels for DPM-Solver++ with `steps` model evaluations: `steps + 1` evenly spaced
    /// levels of this schedule less the cleanest, which the last update jumps past
    /// straight to x̂0 (diffusers' "linspace" spacing with a final σ of 0). Every
    /// evaluation then moves along the ODE; none is spent at the nearly clean level 0.
    pub fn respaced_for_solver(&self, steps: usize) -> Schedule {
        let n = self.len();
        let steps = steps.clamp(1, n.saturating_sub(1).max(1));
        let picks: Vec<usize> = (1..=steps)
            .map(|i| ((i as f64) * (n - 1) as f64 / steps as f64).round() as usize)
            .collect();
        Schedule {
            alphas_cumprod: picks.iter().map(|&i| self.alphas_cumprod[i]).collect(),
            model_timesteps: picks.iter().map(|&i| self.model_timesteps[i]).collect(),
        }
    }

    /// log(α/σ) at level `t`, α = √ᾱ, σ = √(1−ᾱ).
    fn log_snr_half(&self, t: usize) -> f64 {
        let ab = self.alphas_cumprod[t];
        0.5 * (ab / (1.0 - ab)).ln()
    }

    /// One DPM-Solver++(2M) update (Lu et al. 2022, the data-prediction multistep form)
    /// from level `t ≥ 1` to `t − 1`, with x̂0 at `t` and, after the first update, the
    /// x̂0 of the level before (`t + 1`) for the second-order correction:
    /// x_{t−1} = (σ_{t−1}/σ_t) x_t − α_{t−1}(e^{−h} − 1) D,
    /// D = (1 + 1/2r) x̂0_t − (1/2r) x̂0_{t+1}, h = λ_{t−1} − λ_t, r = h_{prev}/h.
    /// MOCO composes x̂0 per part at every step, so the solver takes the composed x̂0.
    pub fn dpmpp_2m_step(&self, x_t: &[f32], x0_hat: &[f32], x0_hat_prev: Option<&[f32]>, t: usize) -> Vec<f32> {
        debug_assert!(t >= 1 && t < self.len());
        let (lam, lam_next) = (self.log_snr_half(t), self.log_snr_half(t - 1));
        let h = lam_next - lam;
        let sigma = (1.0 - self.alphas_cumprod[t]).sqrt();
        let (alpha_next, sigma_next) = (
            self.alphas_cumprod[t - 1].sqrt(),
            (1.0 - self.alphas_cumprod[t - 1]).sqrt(),
        );
        let cx = (sigma_next / sigma) as f32;
        let cd = (-alpha_next * (-h).exp_m1()) as f32;
        match x0_hat_prev {
            Some(prev) if t + 1 < self.len() => {
                let r = (lam - self.log_snr_half(t + 1)) / h;
                let (a, b) = ((1.0 + 0.5 / r) as f32, (0.5 / r) as f32);
                x_t.iter()
                    .zip(x0_hat)
                    .zip(prev)
                    .map(|((x, d), p)| cx * x + cd * (a * d - b * p))
                    .collect()
            }
            _ => x_t.iter().zip(x0_hat).map(|(x, d)| cx * x + cd * d).collect(),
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

    /// Gaussian data N(0, s²): the exact x̂0 is E[x0 | x_t] = α s² x_t / (α² s² + σ²) and
    /// the probability-flow ODE keeps x_t / √(α² s² + σ²) constant, so the solver's end
    /// point is known in closed form.
    fn solver_error(steps: usize, second_order: bool) -> f64 {
        let s2 = 0.25f64;
        let sched = Schedule::cosine(100).respaced_for_solver(steps);
        let n = sched.len();
        let denoise = |x: f32, t: usize| {
            let ab = sched.alphas_cumprod[t];
            (ab.sqrt() * s2 * x as f64 / (ab * s2 + 1.0 - ab)) as f32
        };
        let x_start = 1.7f32;
        let mut x = vec![x_start];
        let mut prev: Option<Vec<f32>> = None;
        for t in (1..n).rev() {
            let d = vec![denoise(x[0], t)];
            x = sched.dpmpp_2m_step(&x, &d, if second_order { prev.as_deref() } else { None }, t);
            prev = Some(d);
        }
        let ab = |t: usize| sched.alphas_cumprod[t];
        let exact = x_start as f64 * (ab(0) * s2 + 1.0 - ab(0)).sqrt() / (ab(n - 1) * s2 + 1.0 - ab(n - 1)).sqrt();
        (x[0] as f64 - exact).abs()
    }

    #[test]
    fn dpm_solver_follows_the_ode_and_its_second_order_pays() {
        // A point mass (x̂0 constant) is solved exactly by one update.
        let s = Schedule::cosine(100).respaced_for_solver(5);
        let (c, eps) = (0.8f32, -1.3f32);
        let at = |t: usize| {
            (
                s.alphas_cumprod[t].sqrt() as f32,
                (1.0 - s.alphas_cumprod[t]).sqrt() as f32,
            )
        };
        let (a3, s3) = at(3);
        let (a2, s2) = at(2);
        let next = s.dpmpp_2m_step(&[a3 * c + s3 * eps], &[c], Some(&[c]), 3);
        assert!((next[0] - (a2 * c + s2 * eps)).abs() < 1e-5, "{next:?}");
        // Gaussian data: the multistep correction beats first order (DDIM) and the error
        // falls faster than linearly with the steps.
        let (e1, e2) = (solver_error(6, false), solver_error(6, true));
        assert!(e2 < 0.5 * e1, "2M {e2} vs DDIM {e1}");
        let e2_fine = solver_error(12, true);
        assert!(e2_fine < 0.4 * e2, "6 steps {e2}, 12 steps {e2_fine}");
        assert_eq!(s.len(), 5);
        assert_eq!(s.model_timesteps, vec![20, 40, 59, 79, 99]);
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
