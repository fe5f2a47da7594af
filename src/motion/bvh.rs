//! BVH import: any rotation-channel order, 3- and 6-channel joints, End Sites; errors
//! name the file and line.

use std::path::Path;

use glam::{Quat, Vec3};

use super::MotionError;
use crate::body::rotation::quat_from_euler_channels;

/// One BVH channel.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Channel {
    Xposition,
    Yposition,
    Zposition,
    Xrotation,
    Yrotation,
    Zrotation,
}

impl Channel {
    fn parse(s: &str) -> Option<Channel> {
        Some(match s.to_ascii_lowercase().as_str() {
            "xposition" => Channel::Xposition,
            "yposition" => Channel::Yposition,
            "zposition" => Channel::Zposition,
            "xrotation" => Channel::Xrotation,
            "yrotation" => Channel::Yrotation,
            "zrotation" => Channel::Zrotation,
            _ => return None,
        })
    }
}

/// A joint of a BVH hierarchy.
#[derive(Clone, Debug)]
pub struct BvhJoint {
    pub name: String,
    pub parent: Option<usize>,
    /// Offset from the parent in the file's units and axes.
    pub offset: Vec3,
    pub channels: Vec<Channel>,
    /// Offset of the End Site below this joint, if any.
    pub end_site: Option<Vec3>,
    /// Index of this joint's first channel in a frame's values.
    pub channel_start: usize,
}

/// A parsed BVH file.
#[derive(Clone, Debug)]
pub struct Bvh {
    /// Where it came from, for error messages.
    pub file: String,
    pub joints: Vec<BvhJoint>,
    pub frame_time_secs: f32,
    /// `frames × channel_count` values, rotations in degrees.
    pub values: Vec<f32>,
    pub channel_count: usize,
}

/// World transforms of one BVH frame, in the file's units and axes.
#[derive(Clone, Debug)]
pub struct BvhPose {
    pub rotations: Vec<Quat>,
    pub positions: Vec<Vec3>,
    /// World position of each joint's End Site (None if it has none).
    pub end_sites: Vec<Option<Vec3>>,
}

struct Tokens<'a> {
    file: &'a str,
    items: Vec<(usize, &'a str)>,
    pos: usize,
}

impl<'a> Tokens<'a> {
    fn err(&self, line: usize, message: impl Into<String>) -> MotionError {
        MotionError::Parse {
            file: self.file.to_string(),
            line,
            message: message.into(),
        }
    }
    fn last_line(&self) -> usize {
        self.items.last().map(|t| t.0).unwrap_or(1)
    }
    fn next(&mut self, what: &str) -> Result<(usize, &'a str), MotionError> {
        let t = self.items.get(self.pos).copied();
        self.pos += 1;
        t.ok_or_else(|| self.err(self.last_line(), format!("file ends where {what} was expected")))
    }
    fn expect(&mut self, word: &str) -> Result<usize, MotionError> {
        let (line, t) = self.next(&format!("`{word}`"))?;
        if t.eq_ignore_ascii_case(word) {
            Ok(line)
        } else {
            Err(self.err(line, format!("expected `{word}`, found `{t}`")))
        }
    }
    fn number(&mut self, what: &str) -> Result<f32, MotionError> {
        let (line, t) = self.next(what)?;
        parse_number(t).ok_or_else(|| self.err(line, format!("expected {what} (a finite number), found `{t}`")))
    }
    fn peek(&self) -> Option<&'a str> {
        self.items.get(self.pos).map(|t| t.1)
    }
}

fn parse_number(t: &str) -> Option<f32> {
    t.parse::<f32>().ok().filter(|v| v.is_finite())
}

/// A BVH file's text: UTF-8 (a byte-order mark dropped, bad bytes replaced), or UTF-16
/// with its mark, as some Windows tools save it (read as "no MOTION section: truncated"
/// before).
fn decode_text(bytes: &[u8]) -> Result<String, String> {
    crate::fsio::decode_text(bytes, "the BVH", true)
}

impl Bvh {
    /// Reads and parses a BVH file.
    pub fn load(path: &Path) -> Result<Bvh, MotionError> {
        let bytes = crate::fsio::read_limited(path, crate::limits::MAX_BVH_BYTES)
            .map_err(|e| MotionError::invalid(&path.display().to_string(), e.message))?;
        let file = path.display().to_string();
        let text = decode_text(&bytes).map_err(|m| MotionError::invalid(&file, m))?;
        Bvh::parse(&text, &file)
    }

    /// Parses BVH text; `file` names it in errors.
    pub fn parse(text: &str, file: &str) -> Result<Bvh, MotionError> {
        let motion_at = text.find("MOTION");
        let (head, motion) = match motion_at {
            Some(i) => (&text[..i], &text[i..]),
            None => {
                let line = text.lines().count().max(1);
                return Err(MotionError::Parse {
                    file: file.to_string(),
                    line,
                    message: "no MOTION section: the file is truncated or not a BVH file".into(),
                });
            }
        };
        let mut items = Vec::new();
        for (i, l) in head.lines().enumerate() {
            for w in l.split_whitespace() {
                items.push((i + 1, w));
            }
        }
        let mut tok = Tokens { file, items, pos: 0 };
        tok.expect("HIERARCHY")?;
        let root_line = tok.expect("ROOT")?;
        let mut joints: Vec<BvhJoint> = Vec::new();
        let mut channel_count = 0usize;
        // Stack of open joints; `None` marks an End Site block.
        let (_, name) = tok.next("the root's name")?;
        let mut stack: Vec<Option<usize>> = Vec::new();
        // Names seen so far: a set, so a file of many joints parses in linear time.
        let mut names = std::collections::HashSet::new();
        open_joint(
            &mut tok,
            &mut joints,
            &mut names,
            &mut stack,
            name.to_string(),
            None,
            &mut channel_count,
        )?;
        while !stack.is_empty() {
            let (line, t) = tok.next("`JOINT`, `End Site` or `}`")?;
            match t.to_ascii_uppercase().as_str() {
                "JOINT" => {
                    let parent = match stack.last() {
                        Some(Some(p)) => *p,
                        _ => return Err(tok.err(line, "JOINT inside an End Site")),
                    };
                    let (_, name) = tok.next("a joint name")?;
                    if joints.len() >= crate::limits::MAX_BVH_JOINTS {
                        return Err(tok.err(
                            line,
                            format!(
                                "more than {} joints; allowed: at most {} (is this a motion capture skeleton?)",
                                crate::limits::MAX_BVH_JOINTS,
                                crate::limits::MAX_BVH_JOINTS
                            ),
                        ));
                    }
                    open_joint(
                        &mut tok,
                        &mut joints,
                        &mut names,
                        &mut stack,
                        name.to_string(),
                        Some(parent),
                        &mut channel_count,
                    )?;
                }
                "END" => {
                    tok.expect("Site")?;
                    tok.expect("{")?;
                    tok.expect("OFFSET")?;
                    let v = Vec3::new(
                        tok.number("an End Site offset")?,
                        tok.number("an End Site offset")?,
                        tok.number("an End Site offset")?,
                    );
                    match stack.last() {
                        Some(Some(p)) => joints[*p].end_site = Some(v),
                        _ => return Err(tok.err(line, "End Site inside an End Site")),
                    }
                    stack.push(None);
                }
                "}" => {
                    stack.pop();
                }
                "ROOT" => return Err(tok.err(line, "a second ROOT: only one skeleton per file is supported")),
                other => return Err(tok.err(line, format!("unexpected `{other}` in the hierarchy"))),
            }
        }
        if let Some(extra) = tok.peek() {
            let line = tok.items[tok.pos].0;
            return Err(tok.err(line, format!("unexpected `{extra}` after the hierarchy")));
        }
        if joints.is_empty() {
            return Err(MotionError::Parse {
                file: file.into(),
                line: root_line,
                message: "no joints".into(),
            });
        }
        let head_lines = head.lines().count();
        let (frame_time_secs, values) = parse_motion(motion, file, head_lines, channel_count)?;
        Ok(Bvh {
            file: file.to_string(),
            joints,
            frame_time_secs,
            values,
            channel_count,
        })
    }

    pub fn frame_count(&self) -> usize {
        self.values.len().checked_div(self.channel_count).unwrap_or(0)
    }

    pub fn fps(&self) -> f32 {
        1.0 / self.frame_time_secs
    }

    pub fn joint_index(&self, name: &str) -> Option<usize> {
        self.joints.iter().position(|j| j.name == name)
    }

    /// Forward kinematics of one frame. A joint's position channels, when present,
    /// replace its offset (BVH semantics), so 6-channel joints everywhere work.
    pub fn pose(&self, frame_idx: usize) -> BvhPose {
        let v = &self.values[frame_idx * self.channel_count..(frame_idx + 1) * self.channel_count];
        let n = self.joints.len();
        let mut rotations = vec![Quat::IDENTITY; n];
        let mut positions = vec![Vec3::ZERO; n];
        let mut end_sites = vec![None; n];
        let mut axes = Vec::with_capacity(3);
        let mut angles = Vec::with_capacity(3);
        for (i, j) in self.joints.iter().enumerate() {
            let mut local_pos = j.offset;
            axes.clear();
            angles.clear();
            for (k, c) in j.channels.iter().enumerate() {
                let x = v[j.channel_start + k];
                match c {
                    Channel::Xposition => local_pos.x = x,
                    Channel::Yposition => local_pos.y = x,
                    Channel::Zposition => local_pos.z = x,
                    Channel::Xrotation => {
                        axes.push(b'X');
                        angles.push(x.to_radians())
                    }
                    Channel::Yrotation => {
                        axes.push(b'Y');
                        angles.push(x.to_radians())
                    }
                    Channel::Zrotation => {
                        axes.push(b'Z');
                        angles.push(x.to_radians())
                    }
                }
            }
            let local_rot = quat_from_euler_channels(&axes, &angles);
            match j.parent {
                None => {
                    rotations[i] = local_rot;
                    positions[i] = local_pos;
                }
                Some(p) => {
                    rotations[i] = (rotations[p] * local_rot).normalize();
                    positions[i] = positions[p] + rotations[p] * local_pos;
                }
            }
            end_sites[i] = j.end_site.map(|e| positions[i] + rotations[i] * e);
        }
        BvhPose {
            rotations,
            positions,
            end_sites,
        }
    }
}

fn open_joint(
    tok: &mut Tokens,
    joints: &mut Vec<BvhJoint>,
    names: &mut std::collections::HashSet<String>,
    stack: &mut Vec<Option<usize>>,
    name: String,
    parent: Option<usize>,
    channel_count: &mut usize,
) -> Result<(), MotionError> {
    tok.expect("{")?;
    tok.expect("OFFSET")?;
    let offset = Vec3::new(
        tok.number("an OFFSET value")?,
        tok.number("an OFFSET value")?,
        tok.number("an OFFSET value")?,
    );
    let line = tok.expect("CHANNELS")?;
    let (count_line, count) = tok.next("the channel count")?;
    let count: usize = count.parse().map_err(|_| {
        tok.err(
            count_line,
            format!("channel count `{count}` of joint `{name}` is not a number"),
        )
    })?;
    if count > 6 {
        return Err(tok.err(
            count_line,
            format!("joint `{name}` has {count} channels; at most 6 are allowed"),
        ));
    }
    let mut channels = Vec::with_capacity(count);
    for _ in 0..count {
        let (l, c) = tok.next("a channel name")?;
        let ch = Channel::parse(c).ok_or_else(|| tok.err(l, format!("unknown channel `{c}` of joint `{name}`")))?;
        if channels.contains(&ch) {
            return Err(tok.err(l, format!("channel `{c}` repeated in joint `{name}`")));
        }
        channels.push(ch);
    }
    if !names.insert(name.clone()) {
        return Err(tok.err(line, format!("joint name `{name}` is used twice")));
    }
    joints.push(BvhJoint {
        name,
        parent,
        offset,
        channels,
        end_site: None,
        channel_start: *channel_count,
    });
    *channel_count += count;
    stack.push(Some(joints.len() - 1));
    Ok(())
}

fn parse_motion(
    motion: &str,
    file: &str,
    first_line: usize,
    channel_count: usize,
) -> Result<(f32, Vec<f32>), MotionError> {
    let err = |line: usize, message: String| MotionError::Parse {
        file: file.to_string(),
        line,
        message,
    };
    let mut lines = motion.lines().enumerate().map(|(i, l)| (first_line + i + 1, l));
    lines.next(); // MOTION
    let mut header = |key: &str| -> Result<(usize, String), MotionError> {
        for (ln, l) in lines.by_ref() {
            let l = l.trim();
            if l.is_empty() {
                continue;
            }
            return match l.strip_prefix(key) {
                Some(rest) => Ok((ln, rest.trim().to_string())),
                None => Err(err(ln, format!("expected `{key}`, found `{l}`"))),
            };
        }
        Err(err(first_line, format!("file ends before `{key}`")))
    };
    let (ln, frames) = header("Frames:")?;
    let frames: usize = frames
        .parse()
        .map_err(|_| err(ln, format!("frame count `{frames}` is not a whole number")))?;
    use crate::limits::{MAX_DURATION_SECS, MAX_FPS, MAX_FRAMES, MIN_FPS};
    if frames > MAX_FRAMES {
        return Err(err(
            ln,
            format!("Frames: {frames}; allowed: at most {MAX_FRAMES} (an hour at 120 fps)"),
        ));
    }
    let (ln, dt) = header("Frame Time:")?;
    let (min_dt, max_dt) = (1.0 / MAX_FPS, 1.0 / MIN_FPS);
    let frame_time = parse_number(&dt).filter(|d| *d > 0.0).ok_or_else(|| {
        err(
            ln,
            format!("Frame Time `{dt}` is not a positive number; allowed: {min_dt} to {max_dt} s"),
        )
    })?;
    if !(min_dt..=max_dt).contains(&frame_time) {
        return Err(err(
            ln,
            format!(
                "Frame Time {} s; allowed: {min_dt} to {max_dt} s ({MIN_FPS} to {MAX_FPS} fps)",
                crate::limits::number(frame_time)
            ),
        ));
    }
    let secs = frames as f64 * frame_time as f64;
    if secs > MAX_DURATION_SECS as f64 {
        return Err(err(
            ln,
            format!("{frames} frames of {frame_time} s make {secs:.0} s; allowed: at most {MAX_DURATION_SECS} s"),
        ));
    }
    let mut values = Vec::with_capacity(frames.min(1 << 20) * channel_count);
    let mut read = 0usize;
    let mut last_line = ln;
    for (ln, l) in lines {
        last_line = ln;
        if l.trim().is_empty() {
            continue;
        }
        if read == frames {
            return Err(err(ln, format!("more frame lines than the {frames} frames declared")));
        }
        let before = values.len();
        for w in l.split_whitespace() {
            let x = w
                .parse::<f32>()
                .map_err(|_| err(ln, format!("`{w}` is not a number")))?;
            if !x.is_finite() {
                return Err(err(ln, format!("frame {read} holds a non-finite value `{w}`")));
            }
            values.push(x);
        }
        let got = values.len() - before;
        if got < channel_count && is_last_line(motion, l) {
            return Err(err(
                ln,
                format!("file ends in the middle of frame {read} ({got} of {channel_count} values): truncated?"),
            ));
        }
        if got != channel_count {
            return Err(err(
                ln,
                format!("frame {read} has {got} values, but the hierarchy declares {channel_count} channels"),
            ));
        }
        read += 1;
    }
    if read < frames {
        return Err(err(
            last_line,
            format!("file ends after {read} of the {frames} frames declared (truncated?)"),
        ));
    }
    Ok((frame_time, values))
}

/// Whether `line` (a slice of `text`) is followed by nothing but whitespace.
fn is_last_line(text: &str, line: &str) -> bool {
    let end = line.as_ptr() as usize - text.as_ptr() as usize + line.len();
    text[end..].trim().is_empty()
}

#[cfg(test)]
mod tests {
    use super::decode_text;

    #[test]
    fn bvh_text_in_utf16_or_with_a_mark_reads_as_utf8_does() {
        let text = "HIERARCHY\nROOT Hips\nMOTION\nFrames: 1\n";
        let le: Vec<u8> = [0xFF, 0xFE]
            .into_iter()
            .chain(text.encode_utf16().flat_map(|u| u.to_le_bytes()))
            .collect();
        let be: Vec<u8> = [0xFE, 0xFF]
            .into_iter()
            .chain(text.encode_utf16().flat_map(|u| u.to_be_bytes()))
            .collect();
        let bom: Vec<u8> = [0xEF, 0xBB, 0xBF].into_iter().chain(text.bytes()).collect();
        for b in [le, be, bom, text.as_bytes().to_vec()] {
            assert_eq!(decode_text(&b).unwrap(), text);
        }
        let bare: Vec<u8> = text.encode_utf16().flat_map(|u| u.to_le_bytes()).collect();
        assert!(decode_text(&bare).unwrap_err().contains("UTF-16"));
        assert!(decode_text(&[0xFF, 0xFE, 0x41]).unwrap_err().contains("truncated"));
    }

    use super::*;

    const TINY: &str = "HIERARCHY\nROOT hips\n{\n OFFSET 0 0 0\n CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation\n JOINT arm\n {\n  OFFSET 10 0 0\n  CHANNELS 3 Zrotation Xrotation Yrotation\n  End Site\n  {\n   OFFSET 5 0 0\n  }\n }\n}\nMOTION\nFrames: 2\nFrame Time: 0.5\n0 100 0 0 0 0 90 0 0\n1 100 0 0 0 0 0 0 90\n";

    #[test]
    fn parses_and_poses_a_tiny_file() {
        let b = Bvh::parse(TINY, "tiny.bvh").unwrap();
        assert_eq!(b.joints.len(), 2);
        assert_eq!(b.frame_count(), 2);
        assert_eq!(b.fps(), 2.0);
        let p = b.pose(0);
        // The arm's own rotation (90° about Z, +X → +Y) turns only what hangs below it.
        assert!((p.positions[1] - Vec3::new(10.0, 100.0, 0.0)).length() < 1e-4);
        assert!((p.end_sites[1].unwrap() - Vec3::new(10.0, 105.0, 0.0)).length() < 1e-4);
        let p = b.pose(1);
        // 90° about Y: +X → -Z.
        assert!((p.end_sites[1].unwrap() - Vec3::new(1.0 + 10.0, 100.0, -5.0)).length() < 1e-4);
    }

    #[test]
    fn malformed_files_name_file_and_line() {
        let cases = [
            (
                TINY.replace("1 100 0 0 0 0 0 0 90\n", ""),
                "line 19",
                "ends after 1 of the 2",
            ),
            (
                TINY.replace("0 100 0 0 0 0 90 0 0", "0 100 0 0 0 0 90 0"),
                "line 19",
                "has 8 values",
            ),
            (
                TINY.replace("1 100 0 0 0 0 0 0 90", "1 100 0 0 0 0 0 0"),
                "line 20",
                "ends in the middle of frame 1",
            ),
            (
                TINY.replace("1 100 0 0 0 0 0 0 90", "1 100 0 0 nan 0 0 0 90"),
                "line 20",
                "non-finite",
            ),
            (
                TINY.replace("CHANNELS 3 Zrotation", "CHANNELS 3 Wrotation"),
                "line 9",
                "unknown channel",
            ),
            (
                TINY.replace("OFFSET 10 0 0", "OFFSET 10 zero 0"),
                "line 8",
                "finite number",
            ),
            (TINY[..60].to_string(), "line 5", "no MOTION"),
            ("not a bvh at all\x00\x01".to_string(), "line 1", "MOTION"),
        ];
        for (text, line, what) in cases {
            let e = Bvh::parse(&text, "bad.bvh").unwrap_err().to_string();
            assert!(
                e.starts_with("bad.bvh:") && e.contains(what) && e.contains(&line.replace("line ", ":")),
                "{e}"
            );
        }
    }
}
