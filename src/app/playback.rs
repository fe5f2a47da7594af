//! Playback: the audio clips mixed and played through cpal, and the clock the playhead
//! follows. While a device plays, the playhead IS the count of samples the device has
//! consumed, so sound and picture cannot drift apart; with no device a wall clock runs
//! instead and the user is told playback is silent.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Instant;

use cpal::traits::{DeviceTrait, HostTrait, StreamTrait};

use crate::encode::audio::{analyze, load_audio, resample, AudioFeatures, SAMPLE_RATE};
use crate::project::{ClipContent, Project};

/// A decoded audio file and what the timeline draws of it.
pub struct AudioData {
    /// Mono at 16 kHz.
    pub samples: Vec<f32>,
    /// Peak envelope, one value per 10 ms.
    pub envelope: Vec<f32>,
    pub features: AudioFeatures,
}

impl AudioData {
    pub const ENVELOPE_SECS: f32 = 0.01;

    pub fn duration_secs(&self) -> f32 {
        self.samples.len() as f32 / SAMPLE_RATE as f32
    }
}

/// Audio files by path, decoded once.
#[derive(Default)]
pub struct AudioCache {
    files: HashMap<PathBuf, Result<Arc<AudioData>, String>>,
}

impl AudioCache {
    /// The decoded file, or why it cannot be read (the message names the file).
    pub fn get(&mut self, path: &Path) -> Result<Arc<AudioData>, String> {
        self.files
            .entry(path.to_path_buf())
            .or_insert_with(|| {
                let clip = load_audio(path).map_err(|e| e.to_string())?;
                // The energy VAD is enough for drawing; the sampler runs Silero itself.
                let features = analyze(&clip, None).map_err(|e| e.to_string())?;
                let hop = (SAMPLE_RATE as f32 * AudioData::ENVELOPE_SECS) as usize;
                let envelope = clip
                    .samples
                    .chunks(hop)
                    .map(|c| c.iter().fold(0.0f32, |m, x| m.max(x.abs())))
                    .collect();
                Ok(Arc::new(AudioData {
                    samples: clip.samples,
                    envelope,
                    features,
                }))
            })
            .clone()
    }
}

/// One audio clip placed on the timeline, at the device's rate.
#[derive(Clone)]
pub struct Segment {
    /// First timeline sample it plays at.
    pub start: u64,
    /// Its samples (already cut to the clip's in point and length).
    pub samples: Arc<Vec<f32>>,
    pub gain: f32,
}

/// Everything that plays, at one sample rate.
#[derive(Clone, Default)]
pub struct Mix {
    pub rate: u32,
    pub segments: Vec<Segment>,
}

impl Mix {
    /// Builds the mix of the project's unmuted audio clips at `rate`.
    pub fn of_project(project: &Project, cache: &mut AudioCache, rate: u32) -> Mix {
        let mut resampled: HashMap<PathBuf, Arc<Vec<f32>>> = HashMap::new();
        let mut segments = Vec::new();
        for track in project.tracks.iter().filter(|t| !t.muted) {
            for clip in &track.clips {
                let ClipContent::Audio { file, in_secs, gain } = &clip.content else {
                    continue;
                };
                let Ok(data) = cache.get(file) else { continue };
                let full = resampled
                    .entry(file.clone())
                    .or_insert_with(|| {
                        Arc::new(if rate == SAMPLE_RATE {
                            data.samples.clone()
                        } else {
                            resample(&data.samples, SAMPLE_RATE, rate).unwrap_or_default()
                        })
                    })
                    .clone();
                let from = ((in_secs * rate as f32) as usize).min(full.len());
                let len = ((clip.duration_secs() * rate as f32) as usize).min(full.len() - from);
                segments.push(Segment {
                    start: (clip.start_secs as f64 * rate as f64).round() as u64,
                    samples: Arc::new(full[from..from + len].to_vec()),
                    gain: *gain,
                });
            }
        }
        Mix { rate, segments }
    }

    /// Fills `out` (mono) with the mix from timeline sample `position`.
    pub fn render(&self, position: u64, out: &mut [f32]) {
        out.fill(0.0);
        let end = position + out.len() as u64;
        for s in &self.segments {
            let s_end = s.start + s.samples.len() as u64;
            if s_end <= position || s.start >= end {
                continue;
            }
            let a = s.start.max(position);
            let b = s_end.min(end);
            for t in a..b {
                out[(t - position) as usize] += s.gain * s.samples[(t - s.start) as usize];
            }
        }
        for x in out.iter_mut() {
            *x = x.clamp(-1.0, 1.0);
        }
    }
}

/// State shared with the audio callback.
struct Shared {
    playing: AtomicBool,
    /// Timeline position in samples at `mix.rate`.
    position: AtomicU64,
    mix: Mutex<Arc<Mix>>,
    /// Loop region in samples.
    loop_region: Mutex<Option<(u64, u64)>>,
    /// When the device last took a buffer, where that buffer started and its length:
    /// the playhead moves smoothly through it instead of jumping a buffer at a time.
    last_fill: Mutex<Option<(Instant, u64, u64)>>,
}

impl Shared {
    /// The callback's work: advances the position by exactly the samples handed out.
    fn fill(&self, out: &mut [f32], channels: usize, scratch: &mut Vec<f32>) {
        let frames = out.len() / channels.max(1);
        if !self.playing.load(Ordering::Acquire) {
            out.fill(0.0);
            return;
        }
        let mix = self.mix.lock().map(|m| m.clone()).unwrap_or_default();
        let region = self.loop_region.lock().map(|r| *r).unwrap_or(None);
        scratch.resize(frames, 0.0);
        let first = self.position.load(Ordering::Acquire);
        if let Ok(mut l) = self.last_fill.lock() {
            *l = Some((Instant::now(), first, frames as u64));
        }
        let mut done = 0;
        while done < frames {
            let mut pos = self.position.load(Ordering::Acquire);
            let mut n = frames - done;
            if let Some((a, b)) = region {
                if pos >= b || pos < a {
                    pos = a;
                }
                n = n.min((b - pos) as usize);
            }
            mix.render(pos, &mut scratch[done..done + n]);
            let mut next = pos + n as u64;
            if let Some((a, b)) = region {
                if next >= b {
                    next = a;
                }
            }
            self.position.store(next, Ordering::Release);
            done += n;
        }
        for (f, frame) in out.chunks_mut(channels.max(1)).enumerate() {
            frame.fill(scratch[f]);
        }
    }
}

impl Default for Playback {
    fn default() -> Self {
        Playback::new()
    }
}

/// The transport: play/pause, seek, and the current time.
pub struct Playback {
    shared: Arc<Shared>,
    stream: Option<cpal::Stream>,
    rate: u32,
    /// Why there is no sound, shown to the user.
    pub notice: Option<String>,
    /// Silent clock: where it started and when.
    silent_from: Option<(Instant, f64)>,
    silent_secs: f64,
}

impl Playback {
    /// Opens the default output device; without one, a silent clock.
    pub fn new() -> Playback {
        let shared = Arc::new(Shared {
            playing: AtomicBool::new(false),
            position: AtomicU64::new(0),
            mix: Mutex::new(Arc::new(Mix::default())),
            loop_region: Mutex::new(None),
            last_fill: Mutex::new(None),
        });
        let mut p = Playback {
            shared,
            stream: None,
            rate: SAMPLE_RATE,
            notice: None,
            silent_from: None,
            silent_secs: 0.0,
        };
        match open_stream(p.shared.clone()) {
            Ok((stream, rate)) => {
                p.stream = Some(stream);
                p.rate = rate;
            }
            Err(e) => p.notice = Some(format!("No audio output ({e}): playback is silent")),
        }
        p
    }

    /// A transport with no device (tests, headless).
    pub fn silent() -> Playback {
        Playback {
            shared: Arc::new(Shared {
                playing: AtomicBool::new(false),
                position: AtomicU64::new(0),
                mix: Mutex::new(Arc::new(Mix::default())),
                loop_region: Mutex::new(None),
                last_fill: Mutex::new(None),
            }),
            stream: None,
            rate: SAMPLE_RATE,
            notice: Some("No audio output: playback is silent".into()),
            silent_from: None,
            silent_secs: 0.0,
        }
    }

    pub fn rate(&self) -> u32 {
        self.rate
    }

    pub fn has_device(&self) -> bool {
        self.stream.is_some()
    }

    pub fn set_mix(&self, mix: Mix) {
        if let Ok(mut m) = self.shared.mix.lock() {
            *m = Arc::new(mix);
        }
    }

    pub fn set_loop(&self, region: Option<(f32, f32)>) {
        let r = self.rate as f64;
        if let Ok(mut l) = self.shared.loop_region.lock() {
            *l = region.map(|(a, b)| ((a as f64 * r) as u64, (b as f64 * r) as u64));
        }
    }

    pub fn is_playing(&self) -> bool {
        self.shared.playing.load(Ordering::Acquire)
    }

    pub fn play(&mut self) {
        if self.stream.is_none() {
            self.silent_from = Some((Instant::now(), self.silent_secs));
        }
        self.shared.playing.store(true, Ordering::Release);
    }

    pub fn pause(&mut self) {
        if self.stream.is_none() {
            self.silent_secs = self.time_secs();
            self.silent_from = None;
        }
        self.shared.playing.store(false, Ordering::Release);
    }

    pub fn seek(&mut self, secs: f32) {
        let secs = secs.max(0.0) as f64;
        self.shared
            .position
            .store((secs * self.rate as f64).round() as u64, Ordering::Release);
        self.silent_secs = secs;
        if self.silent_from.is_some() {
            self.silent_from = Some((Instant::now(), secs));
        }
    }

    /// The playhead: device samples played, or the silent clock (looping like the device).
    pub fn time_secs(&self) -> f64 {
        if self.stream.is_some() {
            let pos = self.shared.position.load(Ordering::Acquire);
            let heard = match self.shared.last_fill.lock().map(|l| *l) {
                // Inside the buffer the device is playing: as far as the time since it
                // took it, never past its end (and not across a loop wrap).
                Ok(Some((at, start, len))) if self.is_playing() && start + len == pos => {
                    start + ((at.elapsed().as_secs_f64() * self.rate as f64) as u64).min(len)
                }
                _ => pos,
            };
            return heard as f64 / self.rate as f64;
        }
        let mut t = match self.silent_from {
            Some((at, from)) => from + at.elapsed().as_secs_f64(),
            None => self.silent_secs,
        };
        if let Ok(Some((a, b))) = self.shared.loop_region.lock().map(|r| *r) {
            let (a, b) = (a as f64 / self.rate as f64, b as f64 / self.rate as f64);
            if t >= b && b > a {
                t = a + (t - a) % (b - a);
            }
        }
        t
    }
}

fn open_stream(shared: Arc<Shared>) -> Result<(cpal::Stream, u32), String> {
    let host = cpal::default_host();
    let device = host.default_output_device().ok_or("no default output device")?;
    let config = device.default_output_config().map_err(|e| e.to_string())?;
    if config.sample_format() != cpal::SampleFormat::F32 {
        return Err(format!("the device wants {:?} samples", config.sample_format()));
    }
    let config: cpal::StreamConfig = config.into();
    let channels = config.channels as usize;
    let rate = config.sample_rate;
    let mut scratch = Vec::new();
    let stream = device
        .build_output_stream(
            config,
            move |out: &mut [f32], _| shared.fill(out, channels, &mut scratch),
            |e| tracing::warn!("audio output: {e}"),
            None,
        )
        .map_err(|e| e.to_string())?;
    stream.play().map_err(|e| e.to_string())?;
    Ok((stream, rate))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ramp_mix(rate: u32) -> Mix {
        // A clip at 1.0 s whose sample k holds k / 1e6, so any offset shows.
        Mix {
            rate,
            segments: vec![Segment {
                start: rate as u64,
                samples: Arc::new((0..rate as usize * 70).map(|k| k as f32 / 1e7).collect()),
                gain: 1.0,
            }],
        }
    }

    #[test]
    fn a_minute_of_callbacks_keeps_sound_on_the_playhead() {
        let rate = 48_000;
        let shared = Shared {
            playing: AtomicBool::new(true),
            position: AtomicU64::new(0),
            mix: Mutex::new(Arc::new(ramp_mix(rate))),
            loop_region: Mutex::new(None),
            last_fill: Mutex::new(None),
        };
        let mut scratch = Vec::new();
        let mut played = 0u64;
        let sizes = [441usize, 512, 1024, 480, 97, 2048];
        let mut i = 0;
        while played < rate as u64 * 60 {
            let n = sizes[i % sizes.len()];
            let mut out = vec![0.0f32; n * 2];
            let before = shared.position.load(Ordering::Acquire);
            shared.fill(&mut out, 2, &mut scratch);
            // What sounds at the playhead is what the clip holds at that time.
            for (f, frame) in out.chunks(2).enumerate() {
                let t = before + f as u64;
                let want = if t >= rate as u64 {
                    (t - rate as u64) as f32 / 1e7
                } else {
                    0.0
                };
                assert_eq!(frame[0], want.clamp(-1.0, 1.0));
                assert_eq!(frame[0], frame[1]);
            }
            played += n as u64;
            i += 1;
        }
        // The clock is exactly the samples handed out: zero drift after a minute.
        assert_eq!(shared.position.load(Ordering::Acquire), played);
    }

    #[test]
    fn loops_wrap_at_the_region_end() {
        let rate = 16_000;
        let shared = Shared {
            playing: AtomicBool::new(true),
            position: AtomicU64::new(0),
            mix: Mutex::new(Arc::new(ramp_mix(rate))),
            loop_region: Mutex::new(Some((16_000, 24_000))),
            last_fill: Mutex::new(None),
        };
        let mut scratch = Vec::new();
        let mut out = vec![0.0; 10_000];
        shared.fill(&mut out, 1, &mut scratch);
        // Starts at the loop start, plays 8000 samples, wraps, plays 2000 more.
        assert_eq!(shared.position.load(Ordering::Acquire), 16_000 + 2_000);
        assert_eq!(out[0], 0.0);
        assert_eq!(out[7_999], 7_999.0 / 1e7);
        assert_eq!(out[8_000], 0.0);
    }

    #[test]
    fn paused_playback_is_silent_and_still() {
        let shared = Shared {
            playing: AtomicBool::new(false),
            position: AtomicU64::new(5),
            mix: Mutex::new(Arc::new(ramp_mix(16_000))),
            loop_region: Mutex::new(None),
            last_fill: Mutex::new(None),
        };
        let mut out = vec![1.0; 64];
        shared.fill(&mut out, 2, &mut Vec::new());
        assert!(out.iter().all(|&x| x == 0.0));
        assert_eq!(shared.position.load(Ordering::Acquire), 5);
    }
}
