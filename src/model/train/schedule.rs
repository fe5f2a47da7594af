//! The learning-rate schedule: linear warm-up, then cosine decay to a tenth.

use super::TrainArgs;

pub(super) fn learning_rate(args: &TrainArgs, step: usize) -> f64 {
    if step < args.warmup {
        return args.lr * (step + 1) as f64 / args.warmup as f64;
    }
    let p = ((step - args.warmup) as f64 / (args.steps.saturating_sub(args.warmup).max(1)) as f64).min(1.0);
    args.lr * (0.1 + 0.9 * 0.5 * (1.0 + (std::f64::consts::PI * p).cos()))
}

/// The EMA decay at `step`: short memory early, `args.ema` once trained a while.
pub(super) fn ema_decay(args: &TrainArgs, step: usize) -> f64 {
    args.ema.min((1.0 + step as f64) / (10.0 + step as f64))
}
