#!/usr/bin/env python3
"""Writes the malformed-input corpus of issue 18 into tests/fixtures/bad/ (standard
library only; deterministic). Each file's expected error is in bad/expected.json."""
import base64, io, json, os, struct, zipfile

HERE = os.path.dirname(os.path.abspath(__file__))
BAD = os.path.join(HERE, "..", "tests", "fixtures", "bad")

def put(name, data):
    with open(os.path.join(BAD, name), "wb") as f:
        f.write(data if isinstance(data, bytes) else data.encode())

# ---- BVH: a two-joint skeleton, edited one field at a time ----
def bvh(frames="2", frame_time="0.5", joints=None, channels="CHANNELS 3 Zrotation Xrotation Yrotation", rows=None):
    joints = joints if joints is not None else (
        " JOINT arm\n {\n  OFFSET 10 0 0\n  " + channels + "\n  End Site\n  {\n   OFFSET 5 0 0\n  }\n }\n")
    rows = rows if rows is not None else "0 100 0 0 0 0 90 0 0\n1 100 0 0 0 0 0 0 90\n"
    return ("HIERARCHY\nROOT hips\n{\n OFFSET 0 0 0\n CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation\n"
            + joints + "}\nMOTION\nFrames: " + frames + "\nFrame Time: " + frame_time + "\n" + rows)

put("frame_time_100000.bvh", bvh(frame_time="100000"))
put("frame_time_1e30.bvh", bvh(frame_time="1e30"))
put("frame_time_zero.bvh", bvh(frame_time="0"))
put("frame_time_negative.bvh", bvh(frame_time="-0.033"))
put("frame_time_tiny.bvh", bvh(frame_time="1e-9"))
put("frames_1e8.bvh", bvh(frames="100000000"))
put("frames_over_an_hour.bvh", bvh(frames="400000", frame_time="0.0333333"))
put("frames_not_a_number.bvh", bvh(frames="two"))
many = "".join(" JOINT j%d\n {\n  OFFSET 1 0 0\n  CHANNELS 0\n }\n" % i for i in range(1100))
put("joints_1100.bvh", bvh(joints=many, rows="0 0 0 0 0 0\n0 0 0 0 0 0\n"))
put("duplicate_joint.bvh", bvh(joints=" JOINT hips\n {\n  OFFSET 1 0 0\n  CHANNELS 0\n }\n", rows="0 0 0 0 0 0\n0 0 0 0 0 0\n"))
put("seven_channels.bvh", bvh(channels="CHANNELS 7 Zrotation Xrotation Yrotation Xposition Yposition Zposition Zrotation"))
put("repeated_channel.bvh", bvh(channels="CHANNELS 3 Zrotation Zrotation Yrotation"))
put("offset_inf.bvh", bvh().replace("OFFSET 10 0 0", "OFFSET 1e39 0 0"))
put("extra_frame.bvh", bvh(rows="0 100 0 0 0 0 90 0 0\n1 100 0 0 0 0 0 0 90\n2 100 0 0 0 0 0 0 90\n"))
put("second_root.bvh", bvh().replace(" JOINT arm", " ROOT arm"))
put("empty.bvh", b"")

# ---- npz: SMPL-X layout, deflated like numpy.savez_compressed ----
def npy(descr, shape, data):
    shape_text = "()" if not shape else "(%d,)" % shape[0] if len(shape) == 1 else "(" + ", ".join(map(str, shape)) + ")"
    h = "{'descr': '%s', 'fortran_order': False, 'shape': %s, }" % (descr, shape_text)
    h += " " * ((64 - (10 + len(h) + 1) % 64) % 64) + "\n"
    return b"\x93NUMPY\x01\x00" + struct.pack("<H", len(h)) + h.encode() + data

def npz(entries):
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z:
        for name, blob in entries:
            z.writestr(name + ".npy", blob)
    return buf.getvalue()

def clip(frames, fps, fps_descr="<f8"):
    fps_bytes = struct.pack("<d", fps) if fps_descr == "<f8" else struct.pack("<i", int(fps))
    return [("poses", npy("<f4", [frames, 165], bytes(frames * 165 * 4))),
            ("trans", npy("<f8", [frames, 3], bytes(frames * 3 * 8))),
            ("mocap_frame_rate", npy(fps_descr, [], fps_bytes))]

put("frame_rate_1e-9.npz", npz(clip(4, 1e-9)))
put("frame_rate_zero.npz", npz(clip(4, 0.0)))
put("frame_rate_1e6.npz", npz(clip(4, 1e6)))
# 4000 frames of rest pose at 1 fps: 3 kB that would be 4000 s of take.
put("frames_4000_at_1fps.npz", npz(clip(4000, 1.0)))
put("poses_shape_overflow.npz", npz([("poses", npy("<f4", [2**62, 2**62], b"")), ("trans", npy("<f8", [1, 3], bytes(24)))]))
put("poses_truncated_data.npz", npz([("poses", npy("<f4", [1000, 165], bytes(100))), ("trans", npy("<f8", [1000, 3], bytes(24000)))]))
put("poses_string_dtype.npz", npz([("poses", npy("<U7", [], b"female\0")), ("trans", npy("<f8", [1, 3], bytes(24)))]))
put("no_poses.npz", npz([("trans", npy("<f8", [1, 3], bytes(24)))]))

def forge_sizes(blob, sizes):
    """Rewrites the uncompressed sizes in every local and central header (zip bombs
    that declare a size, and liars that declare less than they inflate to)."""
    b = bytearray(blob)
    i, k = 0, 0
    while True:
        i = b.find(b"PK\x03\x04", i)
        if i < 0:
            break
        struct.pack_into("<I", b, i + 22, sizes[k]); k += 1; i += 4
    i, k = 0, 0
    while True:
        i = b.find(b"PK\x01\x02", i)
        if i < 0:
            break
        struct.pack_into("<I", b, i + 24, sizes[k]); k += 1; i += 4
    return bytes(b)

small = clip(4, 30.0)
put("bomb_declares_4gib.npz", forge_sizes(npz(small), [0xFFFFFFF0, 200, 200]))
put("bomb_declares_600mib_in_all.npz", forge_sizes(npz(small), [200 << 20, 200 << 20, 200 << 20]))
# Declares 1 kB, inflates to 8 MB of zeros (8 kB on disk).
put("bomb_liar.npz", forge_sizes(npz([("poses", npy("<f4", [12700, 165], bytes(12700 * 165 * 4))),
                                     ("trans", npy("<f8", [12700, 3], bytes(12700 * 24))),
                                     ("mocap_frame_rate", npy("<f8", [], struct.pack("<d", 30.0)))]),
                                [1024, 1024, 136]))

# ---- WAV ----
def wav_header(data_bytes, rate=16000, channels=1):
    return (b"RIFF" + struct.pack("<I", (36 + data_bytes) & 0xFFFFFFFF) + b"WAVEfmt " + struct.pack("<IHHIIHH", 16, 1, channels, rate, rate * channels * 2, channels * 2, 16)
            + b"data" + struct.pack("<I", data_bytes))
put("wav_claims_37_hours.wav", wav_header(0xFFFFFFF0) + bytes(64))
put("wav_zero_rate.wav", wav_header(64, rate=0) + bytes(64))
put("wav_zero_channels.wav", wav_header(64, channels=0) + bytes(64))
put("not_audio.mp3", b"ID3" + bytes(7) + b"this is not an mp3 stream at all" * 8)

# ---- project files ----
def project(settings=None, clips=None, takes=None, audio_clips=None):
    s = {"duration_secs": 20.0, "seed": 0, "steps": 50, "variant": "moco", "step_rule": "ddpm",
         "transition": "diffcollage", "transition_secs": 0.5, "gamma": 0.5,
         "cfg": {"text": 2.5, "audio": 2.5, "trajectory": 2.5, "details": 2.0},
         "trajectory_guidance": True, "smoothing_hz": 6.0}
    s.update(settings or {})
    return json.dumps({"format": "moco-studio-project", "version": 1, "settings": s,
                       "tracks": [{"id": 1, "name": "Text", "kind": "text", "clips": []},
                                  {"id": 2, "name": "Speech", "kind": "audio", "clips": audio_clips or []},
                                  {"id": 3, "name": "Path", "kind": "trajectory", "clips": clips or []}],
                       "takes": takes or [], "next_id": 100}, indent=1)

put("duration_1e30.moco", project({"duration_secs": 1e30}))
put("duration_minus_5.moco", project({"duration_secs": -5}))
put("duration_1e7.moco", project({"duration_secs": 1e7}))
put("duration_overflows_f32.moco", project({"duration_secs": 1e39}))
put("steps_0.moco", project({"steps": 0}))
put("steps_1e6.moco", project({"steps": 1000000}))
put("cfg_minus_1e30.moco", project({"cfg": {"text": -1e30, "audio": 2.5, "trajectory": 2.5, "details": 2.0}}))
put("gamma_2.moco", project({"gamma": 2}))
put("smoothing_50hz.moco", project({"smoothing_hz": 50}))
put("transition_1e9.moco", project({"transition_secs": 1e9}))
put("path_point_1e19.moco", project(clips=[{"id": 10, "start_secs": 0, "end_secs": 2,
                                             "content": {"kind": "trajectory", "points": [[0, 0], [1e19, 0]]}}]))
put("clip_ends_before_start.moco", project(clips=[{"id": 10, "start_secs": 5, "end_secs": 2,
                                                    "content": {"kind": "trajectory", "points": [[0, 0], [1, 0]]}}]))
def take(fps=20.0, frames=1):
    return {"id": 50, "name": "Take 1", "seed": 0, "steps": 50, "variant": "moco", "kept": True, "fps": fps,
            "frames": frames, "has_details": False,
            "rotations": base64.b64encode(struct.pack("<4f", 0, 0, 0, 1) * 55 * min(frames, 1)).decode(),
            "root_translation": base64.b64encode(bytes(12 * min(frames, 1))).decode()}
put("take_fps_1e-9.moco", project(takes=[take(fps=1e-9)]))
put("take_frames_1e18.moco", project(takes=[take(frames=10**18)]))
put("not_json.moco", b"\x00\x01moco?")

# ---- bone maps and rigs ----
put("bone_map_garbage.json", b"{\"version\": 1, \"bones\": [1, 2")
put("bone_map_version_2.json", json.dumps({"version": 2, "bones": {}}))
put("rig_not_glb.glb", b"glTF but not really" * 4)
put("channels_not_a_number.bvh", bvh(channels="CHANNELS three Zrotation Xrotation Yrotation"))
put("newer_version.moco", json.dumps({"format": "moco-studio-project", "version": 99, "settings": {}}))
put("gain_1e38.moco", project(audio_clips=[{"id": 11, "start_secs": 0, "end_secs": 2, "content": {
    "kind": "audio", "file": "/nonexistent/speech.wav", "in_secs": 0, "gain": 1e38}}]))
put("wav_not_riff.wav", b"RIFX" + bytes(60))
put("rig_empty.glb", b"")

# ---- scene JSON (Scene::validate): gains, guidance weights, seams, offsets ----
def scene(conditions, **fields):
    s = {"version": 2, "duration_secs": 4.0, "seed": 0, "steps": 50}
    s.update(fields)
    s["conditions"] = conditions
    return json.dumps(s, indent=1)

SPEECH = "../beat2_scott_20s.wav"  # relative to bad/: a file that exists
put("scene_gain_1e38.scene.json", scene([{"kind": "audio", "file": SPEECH, "gain": 1e38, "start_secs": 0, "end_secs": 2}]))
put("scene_offset_minus_1.scene.json", scene([{"kind": "audio", "file": SPEECH, "offset_secs": -1, "start_secs": 0, "end_secs": 2}]))
put("scene_cfg_minus_1e30.scene.json", scene([], cfg={"text": -1e30, "audio": 2.5, "trajectory": 2.5, "details": 2.0}))
put("scene_cfg_1e39.scene.json", scene([], cfg={"text": 2.5, "audio": 1e39, "trajectory": 2.5, "details": 2.0}))
put("scene_clip_cfg_100.scene.json", scene([{"kind": "text", "prompt": "a person walks", "cfg": 100, "start_secs": 0, "end_secs": 2}]))
put("scene_transition_1e9.scene.json", scene([], transition_secs=1e9))

# ---- float WAVs whose samples are not audio (found by the fuzzer) ----
def float_wav(samples, rate=16000):
    data = struct.pack("<%df" % len(samples), *samples)
    fmt = struct.pack("<HHIIHH", 3, 1, rate, (rate * 4) & 0xFFFFFFFF, 4, 32)
    body = b"WAVE" + b"fmt " + struct.pack("<I", len(fmt)) + fmt + b"data" + struct.pack("<I", len(data)) + data
    return b"RIFF" + struct.pack("<I", len(body)) + body
put("wav_float_nan.wav", float_wav([0.0] * 8 + [float("nan")] + [0.0] * 7))
put("wav_float_1e30.wav", float_wav([0.25] * 16000 + [1e30] + [0.0] * 15))

# ---- what the fuzzer found (fuzz/harness.rs), made by hand ----
# A native FLAC whose picture block declares a 4 GiB MIME type (symphonia 0.5 would
# allocate it before reading), and a float WAV at 1 GHz (one at 2.1 GHz took 15 s to resample).
streaminfo = struct.pack(">HH", 256, 256) + bytes(6) + bytes([0x03, 0xE8, 0x00, 0xF0]) + bytes(4) + bytes(16)
picture = struct.pack(">II", 3, 0xFFFFFFFF) + b"image/png"
put("flac_picture_4gib.flac", b"fLaC" + bytes([0x00]) + len(streaminfo).to_bytes(3, "big") + streaminfo
    + bytes([0x86]) + len(picture).to_bytes(3, "big") + picture)
put("wav_rate_1ghz.wav", float_wav([0.0] * 64, rate=1000000000))
