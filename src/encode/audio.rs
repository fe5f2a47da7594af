//! Audio for speech conditions: loading (WAV of any common kind through hound;
//! MP3/FLAC/OGG through symphonia), mixing to mono, resampling to 16 kHz (rubato), and
//! features per motion frame (20 fps, aligned to frame centres): 40 log-mel bands,
//! onset strength (spectral flux), RMS energy, pitch (f0 + voicing) and speech
//! probability, plus onset times and speech segments.
//!
//! Over 600 lines, two roles kept together for now: decoding (with its guards against
//! malformed files) and the per-frame features; split into `audio/{load, features}.rs`
//! when either grows.

use std::path::{Path, PathBuf};

use realfft::RealFftPlanner;
use rubato::{FftFixedInOut, Resampler};

use super::vad::{self, SileroVad};
use super::{EncodeError, AUDIO_FEATURE_DIM};

/// The rate everything runs at.
pub const SAMPLE_RATE: u32 = 16_000;
/// Motion frames per second.
pub const FRAME_RATE: f32 = 20.0;
/// Samples per motion frame.
pub const HOP: usize = 800;
/// Longest audio accepted: bounds memory (30 min of 16 kHz mono is 115 MB).
pub const MAX_DURATION_SECS: f64 = 30.0 * 60.0;
/// Mel bands.
pub const MEL_BANDS: usize = 40;
/// Analysis step of the spectral features (10 ms), five per motion frame.
const STFT_HOP: usize = 160;
const STFT_WIN: usize = 400;
const N_FFT: usize = 512;

/// Decoded audio, mono at 16 kHz.
#[derive(Clone, Debug)]
pub struct AudioClip {
    pub path: PathBuf,
    pub samples: Vec<f32>,
    pub source_rate: u32,
    pub source_channels: u16,
}

impl AudioClip {
    pub fn duration_secs(&self) -> f32 {
        self.samples.len() as f32 / SAMPLE_RATE as f32
    }
}

/// Files [`load_audio_kept`] keeps decoded (a scene rarely has more speech files).
const KEPT_AUDIO_FILES: usize = 4;

/// A decoded file and what it was decoded from (size, modification time).
type KeptAudio = (PathBuf, u64, Option<std::time::SystemTime>, std::sync::Arc<AudioClip>);

/// [`load_audio`], keeping the last few files decoded: a live edit's pass and the
/// editor's face curves read the same speech files at every edit, and decoding a
/// minute of audio costs more than the rest of preparing them. A file whose size or
/// modification time changed is decoded again.
pub fn load_audio_kept(path: &Path) -> Result<std::sync::Arc<AudioClip>, EncodeError> {
    static KEPT: std::sync::Mutex<Vec<KeptAudio>> = std::sync::Mutex::new(Vec::new());
    let Ok(meta) = std::fs::metadata(path) else {
        // load_audio says why the file cannot be read.
        return load_audio(path).map(std::sync::Arc::new);
    };
    let (len, modified) = (meta.len(), meta.modified().ok());
    let hit = |k: &KeptAudio| k.0 == path && k.1 == len && k.2 == modified && modified.is_some();
    if let Ok(kept) = KEPT.lock() {
        if let Some(k) = kept.iter().find(|k| hit(k)) {
            return Ok(k.3.clone());
        }
    }
    let clip = std::sync::Arc::new(load_audio(path)?);
    if let Ok(mut kept) = KEPT.lock() {
        kept.retain(|k| k.0 != path);
        kept.push((path.to_path_buf(), len, modified, clip.clone()));
        if kept.len() > KEPT_AUDIO_FILES {
            kept.remove(0);
        }
    }
    Ok(clip)
}

fn err(path: &Path, message: impl Into<String>) -> EncodeError {
    EncodeError::Model {
        path: path.display().to_string(),
        message: message.into(),
    }
}

/// Loads an audio file: WAV through hound, anything else through symphonia.
pub fn load_audio(path: &Path) -> Result<AudioClip, EncodeError> {
    // A named pipe would block the decoder forever, a device would never end.
    let f = crate::fsio::open_regular(path).map_err(|e| err(path, e.message))?;
    let len = f.metadata().map(|m| m.len()).unwrap_or(0);
    if len > crate::limits::MAX_AUDIO_BYTES {
        return Err(err(
            path,
            format!(
                "is {len} bytes; allowed: at most {} of audio — cut it first",
                crate::fsio::human_bytes(crate::limits::MAX_AUDIO_BYTES)
            ),
        ));
    }
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .unwrap_or("")
        .to_ascii_lowercase();
    // The file checked above is the one decoded.
    let (interleaved, rate, channels) = if ext == "wav" {
        let mut bytes = Vec::with_capacity(len as usize);
        std::io::Read::read_to_end(&mut std::io::Read::take(f, crate::limits::MAX_AUDIO_BYTES), &mut bytes)
            .map_err(|e| err(path, format!("cannot read: {e}")))?;
        read_wav(std::io::Cursor::new(tidy_riff(&bytes).unwrap_or(bytes)), path)?
    } else {
        let gapless = if ext == "mp3" { lame_gapless(path) } else { None };
        read_symphonia_guarded(Box::new(f), &ext, gapless, path)?
    };
    mono_16k(&interleaved, rate, channels, path)
}

/// [`load_audio`] of a file's bytes in memory, `ext` (`wav`, `mp3`, `flac`, `ogg`)
/// standing for its extension and `path` naming it (the fuzz harness).
pub fn decode_audio_bytes(bytes: Vec<u8>, ext: &str, path: &Path) -> Result<AudioClip, EncodeError> {
    let ext = ext.to_ascii_lowercase();
    let (interleaved, rate, channels) = if ext == "wav" {
        read_wav(std::io::Cursor::new(tidy_riff(&bytes).unwrap_or(bytes)), path)?
    } else {
        let gapless = if ext == "mp3" { lame_gapless_of(&bytes) } else { None };
        read_symphonia_guarded(Box::new(std::io::Cursor::new(bytes)), &ext, gapless, path)?
    };
    mono_16k(&interleaved, rate, channels, path)
}

/// Largest sample magnitude accepted (full scale is 1).
const MAX_SAMPLE: f32 = 1000.0;

/// `Err` unless `rate` is within the documented sample rates.
fn check_rate(rate: u32, path: &Path) -> Result<(), EncodeError> {
    use crate::limits::{MAX_AUDIO_RATE_HZ, MIN_AUDIO_RATE_HZ};
    if rate == 0 {
        return Err(err(path, "sample rate or channel count is zero: the header is corrupt"));
    }
    if !(MIN_AUDIO_RATE_HZ..=MAX_AUDIO_RATE_HZ).contains(&rate) {
        return Err(err(
            path,
            format!(
                "sample rate {rate} Hz; allowed: {MIN_AUDIO_RATE_HZ} to {MAX_AUDIO_RATE_HZ} Hz: the header is corrupt"
            ),
        ));
    }
    Ok(())
}

/// [`read_symphonia`] with a decoder panic (symphonia 0.5 panics on some damaged
/// headers, e.g. a time base of 0) turned into an error naming the file.
fn read_symphonia_guarded(
    mut source: Box<dyn symphonia::core::io::MediaSource>,
    ext: &str,
    gapless: Option<(usize, usize)>,
    path: &Path,
) -> Result<(Vec<f32>, u32, u16), EncodeError> {
    use std::io::{Read, Seek, SeekFrom};
    let io = |e: std::io::Error| err(path, format!("cannot read: {e}"));
    let file_len = source.seek(SeekFrom::End(0)).map_err(io)?;
    source.seek(SeekFrom::Start(0)).map_err(io)?;
    let mut head = Vec::new();
    (&mut source).take(HEAD_BYTES).read_to_end(&mut head).map_err(io)?;
    source.seek(SeekFrom::Start(0)).map_err(io)?;
    check_declared_lengths(&head, file_len).map_err(|m| err(path, m))?;
    std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        read_symphonia(source, ext, gapless, path)
    }))
    .unwrap_or_else(|_| {
        Err(err(
            path,
            "the audio decoder failed on damaged data: the file is corrupt",
        ))
    })
}

/// How much of a file [`check_declared_lengths`] looks at: symphonia's probe searches the
/// first MiB for a format's marker; its metadata blocks follow.
const HEAD_BYTES: u64 = 2 << 20;

/// The places in `bytes` (within the probe's first MiB) where `marker` occurs.
fn markers<'a>(bytes: &'a [u8], marker: &'a [u8]) -> impl Iterator<Item = usize> + 'a {
    let window = &bytes[..bytes.len().min(1 << 20)];
    window
        .windows(marker.len())
        .enumerate()
        .filter(move |(_, w)| *w == marker)
        .map(|(i, _)| i)
}

fn u32_at(b: &[u8], i: usize, big_endian: bool) -> Option<u64> {
    let x: [u8; 4] = b.get(i..i.checked_add(4)?)?.try_into().ok()?;
    Some(if big_endian {
        u32::from_be_bytes(x)
    } else {
        u32::from_le_bytes(x)
    } as u64)
}

/// symphonia 0.5 allocates what a FLAC picture block or a Vorbis comment declares before
/// reading it: 4 GiB from a file of a few bytes (found by fuzzing). Those lengths are
/// checked first against their block (FLAC) or the rest of the file (Vorbis), in the
/// first [`HEAD_BYTES`] of the file, where the probe finds them.
fn check_declared_lengths(head: &[u8], file_len: u64) -> Result<(), String> {
    let damaged = |what: &str, n: u64, room: u64| {
        Err(format!(
            "{what} declares {n} bytes where {room} remain: the file is damaged"
        ))
    };
    // A Vorbis comment: vendor string, count, then length-prefixed comments (LE).
    let comment = |at: usize, room: u64| -> Result<(), String> {
        let Some(vendor) = u32_at(head, at, false) else {
            return Ok(());
        };
        if vendor > room.saturating_sub(8) {
            return damaged("a Vorbis comment's vendor string", vendor, room);
        }
        let mut pos = at as u64 + 8 + vendor;
        let end = at as u64 + room;
        let Some(count) = usize::try_from(pos - 4).ok().and_then(|i| u32_at(head, i, false)) else {
            return Ok(());
        };
        for _ in 0..count {
            let Some(n) = usize::try_from(pos).ok().and_then(|i| u32_at(head, i, false)) else {
                break;
            };
            if n > end.saturating_sub(pos + 4) {
                return damaged("a Vorbis comment", n, end.saturating_sub(pos + 4));
            }
            pos += 4 + n;
        }
        Ok(())
    };
    for start in markers(head, b"fLaC") {
        let mut p = start + 4;
        // Metadata blocks: a type byte (high bit: the last one) and a 24-bit length.
        for _ in 0..4096 {
            let Some(h) = head.get(p..p + 4) else { break };
            let len = u32::from_be_bytes([0, h[1], h[2], h[3]]) as u64;
            let body = p + 4;
            match h[0] & 0x7f {
                // Picture: type, MIME length and text, description length and text, four
                // sizes, data length and data (big-endian).
                6 => {
                    let mut used = 8;
                    for field in ["MIME type", "description", "picture"] {
                        let at = body + used as usize - 4;
                        let Some(n) = u32_at(head, at, true) else { break };
                        if n > len.saturating_sub(used) {
                            return damaged(&format!("a FLAC picture's {field}"), n, len.saturating_sub(used));
                        }
                        used += n + if field == "description" { 20 } else { 4 };
                    }
                }
                4 => comment(body, len)?,
                _ => {}
            }
            if h[0] & 0x80 != 0 {
                break;
            }
            p = body + len as usize;
        }
    }
    for start in markers(head, b"\x03vorbis") {
        let at = start + 7;
        comment(at, file_len.saturating_sub(at as u64))?;
    }
    Ok(())
}

/// Mixes decoded interleaved samples down to mono and resamples them to 16 kHz.
fn mono_16k(interleaved: &[f32], rate: u32, channels: u16, path: &Path) -> Result<AudioClip, EncodeError> {
    if rate == 0 || channels == 0 {
        return Err(err(path, "sample rate or channel count is zero: the header is corrupt"));
    }
    check_rate(rate, path)?;
    let ch = channels as usize;
    let mono: Vec<f32> = interleaved
        .chunks_exact(ch)
        .map(|c| c.iter().sum::<f32>() / ch as f32)
        .collect();
    if mono.is_empty() {
        return Err(err(path, "no audio samples (empty recording)"));
    }
    // A float WAV can hold NaN or huge values; they would turn the audio features and
    // then the whole motion into NaN. Full scale is ±1; 1000 is 60 dB over it.
    if let Some(i) = mono.iter().position(|s| !(s.is_finite() && s.abs() <= MAX_SAMPLE)) {
        return Err(err(
            path,
            format!(
                "sample {i} (at {:.3} s) is {}; allowed: -{MAX_SAMPLE} to {MAX_SAMPLE} (full scale is ±1): the file is damaged",
                i as f64 / rate as f64,
                crate::limits::number(mono[i])
            ),
        ));
    }
    let samples = resample(&mono, rate, SAMPLE_RATE).map_err(|m| err(path, m))?;
    if samples.is_empty() {
        return Err(err(
            path,
            format!(
                "{} samples at {rate} Hz are shorter than one sample at 16 kHz",
                mono.len()
            ),
        ));
    }
    Ok(AudioClip {
        path: path.to_path_buf(),
        samples,
        source_rate: rate,
        source_channels: channels,
    })
}

fn too_long(path: &Path, secs: f64) -> EncodeError {
    err(
        path,
        format!(
            "{:.0} minutes long; at most {:.0} minutes of audio per clip are supported — cut it first",
            secs / 60.0,
            MAX_DURATION_SECS / 60.0
        ),
    )
}

/// A WAV file rebuilt as its `fmt ` and `data` chunks alone, for the WAVs hound
/// refuses though other players read them: an odd-sized chunk without its pad byte
/// (a LIST chunk before `fmt ` gave "Failed to read enough bytes"), and the sizes of
/// 0xFFFFFFFF that ffmpeg writes when it streams to a pipe, where the data runs to the
/// end of the file. A chunk that claims more than the file holds is left to hound's
/// error (a truncated file). `None` when it is no RIFF/WAVE or lacks either
/// chunk: hound then reports on the original bytes.
fn tidy_riff(bytes: &[u8]) -> Option<Vec<u8>> {
    if bytes.len() < 12 || &bytes[..4] != b"RIFF" || &bytes[8..12] != b"WAVE" {
        return None;
    }
    let looks_like_id = |at: usize| {
        bytes
            .get(at..at + 4)
            .is_some_and(|id| id.iter().all(|b| (0x20..0x7f).contains(b)))
    };
    let (mut fmt, mut data) = (None, None);
    let mut pos = 12;
    while pos + 8 <= bytes.len() && data.is_none() {
        let id = &bytes[pos..pos + 4];
        let size = u32::from_le_bytes(bytes[pos + 4..pos + 8].try_into().ok()?) as usize;
        let body = pos + 8;
        let streamed = id == b"data" && size == u32::MAX as usize;
        if !streamed && body.saturating_add(size) > bytes.len() {
            // Truncated: hound names it (a header that claims hours it does not hold).
            return None;
        }
        // A streamed size runs to the end of the file.
        let end = body.saturating_add(size).min(bytes.len());
        match id {
            b"fmt " => fmt = Some(&bytes[body..end]),
            b"data" => data = Some(&bytes[body..end]),
            _ => {}
        }
        pos = end;
        // RIFF pads odd chunks to even sizes; some writers leave the pad byte out.
        if size % 2 == 1 && !looks_like_id(pos) && looks_like_id(pos + 1) {
            pos += 1;
        }
    }
    let (fmt, data) = (fmt?, data?);
    let block = match fmt.get(12..14) {
        Some(b) => u16::from_le_bytes([b[0], b[1]]).max(1) as usize,
        None => 1,
    };
    let data = &data[..data.len() / block * block];
    let chunk = |id: &[u8], body: &[u8], out: &mut Vec<u8>| {
        out.extend_from_slice(id);
        out.extend_from_slice(&(body.len() as u32).to_le_bytes());
        out.extend_from_slice(body);
        if body.len() % 2 == 1 {
            out.push(0);
        }
    };
    let mut out = Vec::with_capacity(data.len() + fmt.len() + 28);
    out.extend_from_slice(b"RIFF\0\0\0\0WAVE");
    chunk(b"fmt ", fmt, &mut out);
    chunk(b"data", data, &mut out);
    let riff = (out.len() - 8) as u32;
    out[4..8].copy_from_slice(&riff.to_le_bytes());
    Some(out)
}

fn read_wav(source: impl std::io::Read + std::io::Seek, path: &Path) -> Result<(Vec<f32>, u32, u16), EncodeError> {
    let mut r = hound::WavReader::new(source).map_err(|e| err(path, format!("not a readable WAV file: {e}")))?;
    let spec = r.spec();
    if spec.sample_rate == 0 || spec.channels == 0 {
        return Err(err(path, "sample rate or channel count is zero: the header is corrupt"));
    }
    check_rate(spec.sample_rate, path)?;
    let secs = r.duration() as f64 / spec.sample_rate as f64;
    if secs > MAX_DURATION_SECS {
        return Err(too_long(path, secs));
    }
    let samples: Result<Vec<f32>, hound::Error> = match spec.sample_format {
        hound::SampleFormat::Float => r.samples::<f32>().collect(),
        hound::SampleFormat::Int => {
            let scale = 1.0 / (1u64 << (spec.bits_per_sample.clamp(1, 32) - 1)) as f32;
            r.samples::<i32>().map(|s| s.map(|v| v as f32 * scale)).collect()
        }
    };
    let samples = samples.map_err(|e| err(path, format!("corrupt or truncated WAV data: {e}")))?;
    Ok((samples, spec.sample_rate, spec.channels))
}

/// Decodes through symphonia; `gapless` is the MP3 encoder delay and padding to trim.
fn read_symphonia(
    source: Box<dyn symphonia::core::io::MediaSource>,
    ext: &str,
    gapless: Option<(usize, usize)>,
    path: &Path,
) -> Result<(Vec<f32>, u32, u16), EncodeError> {
    use symphonia::core::audio::SampleBuffer;
    use symphonia::core::codecs::{DecoderOptions, CODEC_TYPE_NULL};
    use symphonia::core::errors::Error as SymError;
    use symphonia::core::formats::FormatOptions;
    use symphonia::core::io::MediaSourceStream;
    use symphonia::core::meta::MetadataOptions;
    use symphonia::core::probe::Hint;

    let mss = MediaSourceStream::new(source, Default::default());
    let mut hint = Hint::new();
    if !ext.is_empty() {
        hint.with_extension(ext);
    }
    let probed = symphonia::default::get_probe()
        .format(&hint, mss, &FormatOptions::default(), &MetadataOptions::default())
        .map_err(|e| err(path, format!("not a supported audio file (WAV, MP3, FLAC, OGG): {e}")))?;
    let mut format = probed.format;
    let track = format
        .tracks()
        .iter()
        .find(|t| t.codec_params.codec != CODEC_TYPE_NULL)
        .ok_or_else(|| err(path, "no audio track"))?;
    let track_id = track.id;
    let mut decoder = symphonia::default::get_codecs()
        .make(&track.codec_params, &DecoderOptions::default())
        .map_err(|e| err(path, format!("unsupported codec: {e}")))?;
    let mut rate = track.codec_params.sample_rate.unwrap_or(0);
    if rate > 0 {
        check_rate(rate, path)?;
    }
    let mut channels = track.codec_params.channels.map(|c| c.count() as u16).unwrap_or(0);
    if let (Some(n), true) = (track.codec_params.n_frames, rate > 0) {
        if n as f64 / rate as f64 > MAX_DURATION_SECS {
            return Err(too_long(path, n as f64 / rate as f64));
        }
    }
    let mut out: Vec<f32> = Vec::new();
    loop {
        let packet = match format.next_packet() {
            Ok(p) => p,
            Err(SymError::IoError(e)) if e.kind() == std::io::ErrorKind::UnexpectedEof => break,
            Err(SymError::ResetRequired) => break,
            Err(e) => return Err(err(path, format!("corrupt audio stream: {e}"))),
        };
        if packet.track_id() != track_id {
            continue;
        }
        let decoded = match decoder.decode(&packet) {
            Ok(d) => d,
            // A damaged packet is skipped, as players do.
            Err(SymError::DecodeError(_)) => continue,
            Err(e) => return Err(err(path, format!("cannot decode: {e}"))),
        };
        let spec = *decoded.spec();
        check_rate(spec.rate, path)?;
        rate = spec.rate;
        channels = spec.channels.count() as u16;
        let mut buf = SampleBuffer::<f32>::new(decoded.capacity() as u64, spec);
        buf.copy_interleaved_ref(decoded);
        out.extend_from_slice(buf.samples());
        if rate > 0 && channels > 0 && out.len() as f64 / (rate as f64 * channels as f64) > MAX_DURATION_SECS {
            return Err(too_long(path, out.len() as f64 / (rate as f64 * channels as f64)));
        }
    }
    // MP3 encoders delay the signal and pad its end; the LAME tag records by how much.
    if let (Some((delay, padding)), true) = (gapless, channels > 0) {
        let ch = channels as usize;
        let start = ((delay + MP3_DECODER_DELAY) * ch).min(out.len());
        let end = out
            .len()
            .saturating_sub(padding.saturating_sub(MP3_DECODER_DELAY) * ch)
            .max(start);
        out = out[start..end].to_vec();
    }
    Ok((out, rate, channels))
}

/// Samples an MP3 decoder adds before the signal (the synthesis filter bank's delay).
const MP3_DECODER_DELAY: usize = 529;

/// Encoder delay and end padding (samples) from an MP3's LAME tag, if it has one.
fn lame_gapless(path: &Path) -> Option<(usize, usize)> {
    let mut head = vec![0u8; 4096];
    let n = std::io::Read::read(&mut std::fs::File::open(path).ok()?, &mut head).ok()?;
    lame_gapless_of(&head[..n])
}

/// [`lame_gapless`] of a file's first bytes.
fn lame_gapless_of(head: &[u8]) -> Option<(usize, usize)> {
    let head = &head[..head.len().min(4096)];
    // Skip an ID3v2 tag: 10-byte header with a 28-bit synchsafe size.
    let skip = if head.len() > 10 && &head[..3] == b"ID3" {
        10 + head[6..10].iter().fold(0usize, |a, b| (a << 7) | (*b as usize & 0x7f))
    } else {
        0
    };
    let frame = head.get(skip..)?;
    let xing = frame.windows(4).take(64).position(|w| w == b"Xing" || w == b"Info")?;
    let flags = u32::from_be_bytes(frame.get(xing + 4..xing + 8)?.try_into().ok()?);
    let mut at = xing + 8;
    for (bit, len) in [(1u32, 4usize), (2, 4), (4, 100), (8, 4)] {
        if flags & bit != 0 {
            at += len;
        }
    }
    if frame.get(at..at + 4)? != b"LAME" {
        return None;
    }
    let b = frame.get(at + 21..at + 24)?;
    let delay = ((b[0] as usize) << 4) | (b[1] as usize >> 4);
    let padding = ((b[1] as usize & 0x0f) << 8) | b[2] as usize;
    Some((delay, padding))
}

/// Resamples mono audio, compensating the resampler's delay so time stays aligned.
pub fn resample(mono: &[f32], from: u32, to: u32) -> Result<Vec<f32>, String> {
    if from == to {
        return Ok(mono.to_vec());
    }
    let mut r = FftFixedInOut::<f32>::new(from as usize, to as usize, 1024, 1)
        .map_err(|e| format!("cannot resample from {from} Hz: {e}"))?;
    let delay = r.output_delay();
    let want = (mono.len() as f64 * to as f64 / from as f64).round() as usize;
    let mut out: Vec<f32> = Vec::with_capacity(want + delay + 2048);
    let mut pos = 0;
    while out.len() < want + delay {
        let need = r.input_frames_next();
        let chunk: Vec<f32> = if pos + need <= mono.len() {
            mono[pos..pos + need].to_vec()
        } else {
            let mut c = mono[pos.min(mono.len())..].to_vec();
            c.resize(need, 0.0);
            c
        };
        pos += need;
        let o = r
            .process(&[chunk], None)
            .map_err(|e| format!("resampling failed: {e}"))?;
        out.extend_from_slice(&o[0]);
    }
    Ok(out[delay..delay + want].to_vec())
}

/// What the audio analysis gives.
#[derive(Clone, Debug)]
pub struct AudioFeatures {
    /// Motion frames covered: round(duration × 20).
    pub frames: usize,
    /// `frames × AUDIO_FEATURE_DIM`, normalised.
    pub features: Vec<f32>,
    /// Onset times in seconds.
    pub onsets_secs: Vec<f32>,
    /// RMS energy per frame in dB (not normalised), for plots.
    pub energy_db: Vec<f32>,
    /// Speech segments (start, end) in seconds.
    pub speech_segments: Vec<(f32, f32)>,
    /// Whether the speech probability came from Silero (else the energy VAD).
    pub silero: bool,
}

fn hz_to_mel(f: f32) -> f32 {
    2595.0 * (1.0 + f / 700.0).log10()
}

fn mel_to_hz(m: f32) -> f32 {
    700.0 * (10f32.powf(m / 2595.0) - 1.0)
}

/// Triangular mel filters over the `N_FFT/2 + 1` bins, 20–7600 Hz (HTK mel scale).
fn mel_filters() -> Vec<Vec<f32>> {
    let bins = N_FFT / 2 + 1;
    let (lo, hi) = (hz_to_mel(20.0), hz_to_mel(7600.0));
    let edges: Vec<f32> = (0..MEL_BANDS + 2)
        .map(|i| mel_to_hz(lo + (hi - lo) * i as f32 / (MEL_BANDS + 1) as f32))
        .collect();
    let bin_hz = SAMPLE_RATE as f32 / N_FFT as f32;
    (0..MEL_BANDS)
        .map(|b| {
            (0..bins)
                .map(|k| {
                    let f = k as f32 * bin_hz;
                    let (l, c, r) = (edges[b], edges[b + 1], edges[b + 2]);
                    if f > l && f < c {
                        (f - l) / (c - l)
                    } else if f >= c && f < r {
                        (r - f) / (r - c)
                    } else {
                        0.0
                    }
                })
                .collect()
        })
        .collect()
}

/// YIN pitch of a window: (f0 Hz, voicing in [0, 1]).
fn yin(x: &[f32]) -> (f32, f32) {
    let (min_lag, max_lag) = (SAMPLE_RATE as usize / 400, SAMPLE_RATE as usize / 70);
    let w = x.len().saturating_sub(max_lag + 1);
    if w < 64 {
        return (0.0, 0.0);
    }
    let energy: f32 = x[..w].iter().map(|v| v * v).sum();
    if energy < 1e-8 {
        return (0.0, 0.0);
    }
    let mut d = vec![0.0f32; max_lag + 2];
    for (lag, dl) in d.iter_mut().enumerate().skip(1) {
        *dl = (0..w).map(|i| (x[i] - x[i + lag]).powi(2)).sum();
    }
    // Cumulative mean normalised difference.
    let mut cm = vec![1.0f32; max_lag + 2];
    let mut running = 0.0;
    for lag in 1..=max_lag + 1 {
        running += d[lag];
        cm[lag] = if running > 0.0 {
            d[lag] * lag as f32 / running
        } else {
            1.0
        };
    }
    let mut best = (min_lag..=max_lag)
        .min_by(|&a, &b| cm[a].total_cmp(&cm[b]))
        .unwrap_or(min_lag);
    if let Some(first) = (min_lag..=max_lag).find(|&l| cm[l] < 0.15) {
        // The first dip under the threshold, walked down to its minimum (avoids octave errors).
        let mut l = first;
        while l < max_lag && cm[l + 1] < cm[l] {
            l += 1;
        }
        best = l;
    }
    let (a, b, c) = (cm[best - 1], cm[best], cm[best + 1]);
    let denom = a - 2.0 * b + c;
    let shift = if denom.abs() > 1e-9 {
        (0.5 * (a - c) / denom).clamp(-1.0, 1.0)
    } else {
        0.0
    };
    let f0 = SAMPLE_RATE as f32 / (best as f32 + shift);
    (f0, (1.0 - b).clamp(0.0, 1.0))
}

/// Analyses a clip; with `vad` the speech probability is Silero's, else energy-based.
pub fn analyze(clip: &AudioClip, vad: Option<&SileroVad>) -> Result<AudioFeatures, EncodeError> {
    let x = &clip.samples;
    let frames = ((x.len() as f64 / SAMPLE_RATE as f64) * FRAME_RATE as f64).round() as usize;
    if frames == 0 {
        return Err(err(&clip.path, "shorter than one motion frame (50 ms)"));
    }
    let at = |i: isize| -> f32 {
        if i < 0 {
            0.0
        } else {
            x.get(i as usize).copied().unwrap_or(0.0)
        }
    };
    // Log-mel at 100 Hz, frame i centred on sample 160 i + 80.
    let n_stft = frames * 5;
    let mut planner = RealFftPlanner::<f32>::new();
    let fft = planner.plan_fft_forward(N_FFT);
    let window: Vec<f32> = (0..STFT_WIN)
        .map(|i| 0.5 - 0.5 * (std::f32::consts::TAU * i as f32 / STFT_WIN as f32).cos())
        .collect();
    let filters = mel_filters();
    let mut buf = fft.make_input_vec();
    let mut spec = fft.make_output_vec();
    let mut logmel = vec![0.0f32; n_stft * MEL_BANDS];
    for i in 0..n_stft {
        let centre = (i * STFT_HOP + STFT_HOP / 2) as isize;
        buf.fill(0.0);
        for k in 0..STFT_WIN {
            buf[k] = at(centre - (STFT_WIN / 2) as isize + k as isize) * window[k];
        }
        fft.process(&mut buf, &mut spec)
            .map_err(|e| err(&clip.path, format!("FFT failed: {e}")))?;
        let power: Vec<f32> = spec.iter().map(|c| c.norm_sqr()).collect();
        for (b, f) in filters.iter().enumerate() {
            let e: f32 = f.iter().zip(&power).map(|(w, p)| w * p).sum();
            logmel[i * MEL_BANDS + b] = (e + 1e-10).ln();
        }
    }
    // Onset strength: positive spectral flux of the log-mel, mean over bands.
    let mut flux = vec![0.0f32; n_stft];
    for i in 1..n_stft {
        let (a, b) = (
            &logmel[(i - 1) * MEL_BANDS..i * MEL_BANDS],
            &logmel[i * MEL_BANDS..(i + 1) * MEL_BANDS],
        );
        flux[i] = a.iter().zip(b).map(|(p, q)| (q - p).max(0.0)).sum::<f32>() / MEL_BANDS as f32;
    }
    let onsets_secs = pick_onsets(&flux);
    // Speech probability per 32 ms chunk, then at motion frame centres.
    let (probs, silero) = match vad {
        Some(v) => (vad::gated_probabilities(&v.speech_probabilities(x)?, x), true),
        None => (vad::energy_probabilities(x), false),
    };
    let speech_segments = vad::speech_segments(&probs);
    let mut features = vec![0.0f32; frames * AUDIO_FEATURE_DIM];
    let mut energy_db = vec![0.0f32; frames];
    for k in 0..frames {
        let f = &mut features[k * AUDIO_FEATURE_DIM..(k + 1) * AUDIO_FEATURE_DIM];
        for b in 0..MEL_BANDS {
            f[b] = (0..5).map(|s| logmel[(5 * k + s) * MEL_BANDS + b]).sum::<f32>() / 5.0;
        }
        f[MEL_BANDS] = (0..5).map(|s| flux[5 * k + s]).fold(0.0, f32::max);
        let seg: Vec<f32> = (0..HOP).map(|i| at((k * HOP + i) as isize)).collect();
        let rms = (seg.iter().map(|v| v * v).sum::<f32>() / HOP as f32).sqrt();
        energy_db[k] = 20.0 * (rms + 1e-8).log10();
        f[MEL_BANDS + 1] = energy_db[k];
        let win: Vec<f32> = (0..HOP + 240)
            .map(|i| at((k * HOP) as isize - 120 + i as isize))
            .collect();
        let (f0, voicing) = yin(&win);
        f[MEL_BANDS + 2] = if voicing > 0.5 && f0 > 0.0 {
            (f0 / 150.0).ln() / 0.5
        } else {
            0.0
        };
        f[MEL_BANDS + 3] = voicing;
        let t = (k as f32 + 0.5) / FRAME_RATE;
        let c = ((t * SAMPLE_RATE as f32 / vad::CHUNK_SAMPLES as f32) as usize).min(probs.len().saturating_sub(1));
        f[MEL_BANDS + 4] = probs.get(c).copied().unwrap_or(0.0);
    }
    // Per-clip standardisation of the level-dependent features (mel, flux, energy), so
    // a recording's gain does not matter.
    for d in 0..MEL_BANDS + 2 {
        let vals: Vec<f32> = (0..frames).map(|k| features[k * AUDIO_FEATURE_DIM + d]).collect();
        let mean = vals.iter().sum::<f32>() / frames as f32;
        let std = (vals.iter().map(|v| (v - mean).powi(2)).sum::<f32>() / frames as f32)
            .sqrt()
            .max(1e-3);
        for k in 0..frames {
            let v = &mut features[k * AUDIO_FEATURE_DIM + d];
            *v = (*v - mean) / std;
        }
    }
    Ok(AudioFeatures {
        frames,
        features,
        onsets_secs,
        energy_db,
        speech_segments,
        silero,
    })
}

/// Onsets: local maxima of the 100 Hz flux within ±50 ms that rise above a moving
/// threshold (local mean + 0.5 · global std), at least 100 ms apart.
fn pick_onsets(flux: &[f32]) -> Vec<f32> {
    let n = flux.len();
    if n == 0 {
        return Vec::new();
    }
    let mean = flux.iter().sum::<f32>() / n as f32;
    let std = (flux.iter().map(|v| (v - mean).powi(2)).sum::<f32>() / n as f32).sqrt();
    let mut out: Vec<f32> = Vec::new();
    for i in 0..n {
        let lo = i.saturating_sub(5);
        let hi = (i + 5).min(n - 1);
        if (lo..=hi).any(|j| flux[j] > flux[i]) {
            continue;
        }
        let (a, b) = (i.saturating_sub(30), (i + 30).min(n - 1));
        let local = flux[a..=b].iter().sum::<f32>() / (b - a + 1) as f32;
        if flux[i] > local + 0.5 * std && flux[i] > 1e-3 {
            let t = (i * STFT_HOP + STFT_HOP / 2) as f32 / SAMPLE_RATE as f32;
            if out.last().is_none_or(|&p| t - p >= 0.1) {
                out.push(t);
            }
        }
    }
    out
}
