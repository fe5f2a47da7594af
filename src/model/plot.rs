//! A small line plot as PNG (loss curves), with the image crate.

use std::path::Path;

use image::{Rgb, RgbImage};

/// A series of (x, y) points and its colour.
pub type Series<'a> = (&'a [(f64, f64)], [u8; 3]);

/// Draws series on a log-y plot with axes.
pub fn plot_png(series: &[Series], path: &Path) -> Result<(), image::ImageError> {
    let (w, h) = (800u32, 480u32);
    let (ml, mr, mt, mb) = (50.0, 20.0, 20.0, 40.0);
    let mut img = RgbImage::from_pixel(w, h, Rgb([255, 255, 255]));
    let pts: Vec<(f64, f64)> = series
        .iter()
        .flat_map(|(s, _)| s.iter().copied())
        .filter(|p| p.1 > 0.0 && p.1.is_finite())
        .collect();
    if pts.is_empty() {
        return crate::fsio::save_png_atomic(&img, path);
    }
    let (x0, x1) = pts
        .iter()
        .fold((f64::MAX, f64::MIN), |a, p| (a.0.min(p.0), a.1.max(p.0)));
    let (y0, y1) = pts.iter().fold((f64::MAX, f64::MIN), |a, p| {
        (a.0.min(p.1.log10()), a.1.max(p.1.log10()))
    });
    let (y0, y1) = (y0.floor(), y1.ceil().max(y0.floor() + 1.0));
    let x1 = if x1 > x0 { x1 } else { x0 + 1.0 };
    let to_px = |x: f64, y: f64| -> (f64, f64) {
        let px = ml + (x - x0) / (x1 - x0) * (w as f64 - ml - mr);
        let py = h as f64 - mb - (y.log10() - y0) / (y1 - y0) * (h as f64 - mt - mb);
        (px, py)
    };
    let mut put = |x: f64, y: f64, c: Rgb<u8>| {
        if x >= 0.0 && y >= 0.0 && (x as u32) < w && (y as u32) < h {
            img.put_pixel(x as u32, y as u32, c);
        }
    };
    // Axes and a grid line per decade.
    for i in 0..(w as i32 - 70) {
        put(ml + i as f64, h as f64 - mb, Rgb([0, 0, 0]));
    }
    for i in 0..(h as i32 - 60) {
        put(ml, mt + i as f64, Rgb([0, 0, 0]));
    }
    let mut dec = y0;
    while dec <= y1 {
        let (_, py) = to_px(x0, 10f64.powf(dec));
        for i in (0..(w as i32 - 70)).step_by(4) {
            put(ml + i as f64, py, Rgb([200, 200, 200]));
        }
        dec += 1.0;
    }
    for (s, c) in series {
        let c = Rgb(*c);
        let valid: Vec<&(f64, f64)> = s.iter().filter(|p| p.1 > 0.0 && p.1.is_finite()).collect();
        for pair in valid.windows(2) {
            let (a, b) = (to_px(pair[0].0, pair[0].1), to_px(pair[1].0, pair[1].1));
            let steps = ((b.0 - a.0).abs().max((b.1 - a.1).abs()).ceil() as usize).max(1);
            for k in 0..=steps {
                let f = k as f64 / steps as f64;
                put(a.0 + (b.0 - a.0) * f, a.1 + (b.1 - a.1) * f, c);
                put(a.0 + (b.0 - a.0) * f, a.1 + (b.1 - a.1) * f + 1.0, c);
            }
        }
        if valid.len() == 1 {
            let p = to_px(valid[0].0, valid[0].1);
            for dx in -2..=2 {
                for dy in -2..=2 {
                    put(p.0 + dx as f64, p.1 + dy as f64, c);
                }
            }
        }
    }
    crate::fsio::save_png_atomic(&img, path)
}
