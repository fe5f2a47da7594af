#!/usr/bin/env python3
"""Writes the seed corpus of the binary and BVH fuzz targets (fuzz/corpus/<target>/)
from the test fixtures: small cuts, so each execution takes microseconds, plus the
small files of tests/fixtures/bad. Standard library only, deterministic. The scene,
project and bone-map seeds are written by `cargo run --release --example fuzz --
--make-seeds` (through the program's own types). See docs/fuzz.md."""

import json
import struct
import wave
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
FIX = ROOT / "tests" / "fixtures"
BAD = FIX / "bad"
OUT = ROOT / "fuzz" / "corpus"


def out(target, name, data):
    d = OUT / target
    d.mkdir(parents=True, exist_ok=True)
    (d / name).write_bytes(data)


def copy_bad(target, suffixes, max_bytes=4096):
    for p in sorted(BAD.iterdir()):
        if p.suffix in suffixes and p.stat().st_size <= max_bytes:
            out(target, "bad-" + p.name, p.read_bytes())


# ------------------------------------------------------------------ BVH


def bvh_cut(path, frames):
    text = path.read_text()
    head, motion = text.split("MOTION", 1)
    lines = motion.strip("\n").split("\n")
    frame_time = next(l for l in lines if l.startswith("Frame Time"))
    data = [l for l in lines[1:] if l.strip() and not l.startswith("Frame")]
    body = "\n".join(data[:frames])
    return (head + f"MOTION\nFrames: {frames}\n{frame_time}\n{body}\n").encode()


def bvh():
    out("bvh", "seed-bandai_walk_3f.bvh", bvh_cut(FIX / "bandai_walk_normal.bvh", 3))
    out("bvh", "seed-bandai_bye_1f.bvh", bvh_cut(FIX / "bandai_bye_normal.bvh", 1))
    out("bvh", "seed-cmu_walk_2f.bvh", bvh_cut(FIX / "cmu_07_01_walk.bvh", 2))
    copy_bad("bvh", {".bvh"})


# ------------------------------------------------------------------ npz / npy


def npy_parse(b):
    n = struct.unpack("<H", b[8:10])[0]
    header = b[10 : 10 + n].decode()
    return header, b[10 + n :]


def npy_write(descr, shape, data):
    shape_s = "(" + ", ".join(str(s) for s in shape) + ("," if len(shape) == 1 else "") + ")"
    h = "{'descr': '%s', 'fortran_order': False, 'shape': %s, }" % (descr, shape_s)
    pad = 64 - (10 + len(h) + 1) % 64
    h = h + " " * pad + "\n"
    return b"\x93NUMPY\x01\x00" + struct.pack("<H", len(h)) + h.encode() + data


def take_arrays(frames):
    """The four take arrays of the BEAT2 fixture's first `frames` frames."""
    z = zipfile.ZipFile(FIX / "beat2_scott_3s.npz")
    _, poses = npy_parse(z.read("poses.npy"))
    _, trans = npy_parse(z.read("trans.npy"))
    _, expr = npy_parse(z.read("expressions.npy"))
    _, rate = npy_parse(z.read("mocap_frame_rate.npy"))
    return [
        ("poses", npy_write("<f4", (frames, 165), poses[: frames * 165 * 4])),
        ("trans", npy_write("<f8", (frames, 3), trans[: frames * 3 * 8])),
        ("expressions", npy_write("<f8", (frames, 100), expr[: frames * 100 * 8])),
        ("mocap_frame_rate", npy_write("<i4", (), rate[:4])),
    ]


def npz_bytes(arrays, compression=zipfile.ZIP_STORED):
    import io

    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression) as z:
        for name, data in arrays:
            info = zipfile.ZipInfo(name + ".npy", date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = compression
            z.writestr(info, data)
    return buf.getvalue()


def npz():
    a2 = take_arrays(2)
    out("npz", "seed-take_2f.npz", npz_bytes(a2))
    out("npz", "seed-take_1f_deflated.npz", npz_bytes(take_arrays(1), zipfile.ZIP_DEFLATED))
    out("npz", "seed-take_2f_no_expressions.npz", npz_bytes([a for a in a2 if a[0] != "expressions"]))
    copy_bad("npz", {".npz"})
    sep = b"\n=NPY=\n"
    out("npy", "seed-take_2f.npy", sep.join(d for _, d in a2))
    out("npy", "seed-take_1f.npy", sep.join(d for _, d in take_arrays(1)))
    # poses, trans and an empty expressions entry, then the frame rate as f8.
    a = take_arrays(1)
    out(
        "npy",
        "seed-take_1f_f8_rate.npy",
        sep.join([a[0][1], a[1][1], b"", npy_write("<f8", (1,), struct.pack("<d", 30.0))]),
    )


# ------------------------------------------------------------------ audio


def wav_bytes(frames, rate, channels, sampwidth):
    import io

    buf = io.BytesIO()
    w = wave.open(buf, "wb")
    w.setnchannels(channels)
    w.setsampwidth(sampwidth)
    w.setframerate(rate)
    w.writeframes(frames)
    w.close()
    return buf.getvalue()


def pcm16(path, secs):
    w = wave.open(str(path), "rb")
    n = int(w.getframerate() * secs)
    return w.readframes(n), w.getframerate(), w.getnchannels()


def float_wav(samples16, rate, channels):
    data = b"".join(struct.pack("<f", s / 32768.0) for s in struct.unpack("<%dh" % (len(samples16) // 2), samples16))
    fmt = struct.pack("<HHIIHH", 3, channels, rate, rate * channels * 4, channels * 4, 32)
    body = b"WAVE" + b"fmt " + struct.pack("<I", len(fmt)) + fmt + b"data" + struct.pack("<I", len(data)) + data
    return b"RIFF" + struct.pack("<I", len(body)) + body


def crc(data, poly, bits, init=0):
    """MSB-first CRC without reflection (FLAC's CRC-8 and CRC-16, Ogg's CRC-32)."""
    top, mask, c = 1 << (bits - 1), (1 << bits) - 1, init
    for b in data:
        c ^= b << (bits - 8)
        for _ in range(8):
            c = ((c << 1) ^ poly) & mask if c & top else (c << 1) & mask
    return c


def crc8(data):
    return crc(data, 0x07, 8)


def crc16(data):
    return crc(data, 0x8005, 16)


class Bits:
    def __init__(self):
        self.v, self.n, self.out = 0, 0, bytearray()

    def put(self, value, bits):
        for i in range(bits - 1, -1, -1):
            self.v = (self.v << 1) | ((value >> i) & 1)
            self.n += 1
            if self.n == 8:
                self.out.append(self.v)
                self.v, self.n = 0, 0

    def align(self):
        while self.n:
            self.put(0, 1)


def utf8_number(n):
    if n < 0x80:
        return bytes([n])
    if n < 0x800:
        return bytes([0xC0 | (n >> 6), 0x80 | (n & 0x3F)])
    return bytes([0xE0 | (n >> 12), 0x80 | ((n >> 6) & 0x3F), 0x80 | (n & 0x3F)])


def flac_frames(samples, rate, block=256):
    """FLAC frames of 16-bit mono samples, each subframe VERBATIM (no prediction)."""
    frames = []
    rate_code = {16000: 0b0101, 44100: 0b1001, 48000: 0b1010}[rate]
    for k, start in enumerate(range(0, len(samples), block)):
        chunk = samples[start : start + block]
        b = Bits()
        b.put(0b11111111111110, 14)
        b.put(0, 1)
        b.put(0, 1)  # fixed block size
        b.put(0b0111, 4)  # block size: 16-bit value at the end of the header
        b.put(rate_code, 4)
        b.put(0b0000, 4)  # mono
        b.put(0b100, 3)  # 16 bits per sample
        b.put(0, 1)
        head = bytes(b.out) + utf8_number(k) + struct.pack(">H", len(chunk) - 1)
        head += bytes([crc8(head)])
        b = Bits()
        b.out = bytearray(head)
        b.put(0, 1)
        b.put(0b000001, 6)  # VERBATIM
        b.put(0, 1)
        for s in chunk:
            b.put(s & 0xFFFF, 16)
        b.align()
        frame = bytes(b.out)
        frames.append(frame + struct.pack(">H", crc16(frame)))
    return frames


def flac_streaminfo(samples, rate, block=256):
    b = Bits()
    b.put(block, 16)
    b.put(block, 16)
    b.put(0, 24)
    b.put(0, 24)
    b.put(rate, 20)
    b.put(0, 3)  # channels - 1
    b.put(15, 5)  # bits - 1
    b.put(len(samples), 36)
    return bytes(b.out) + bytes(16)  # no MD5


def flac_bytes(samples, rate):
    info = flac_streaminfo(samples, rate)
    return b"fLaC" + bytes([0x80]) + len(info).to_bytes(3, "big") + info + b"".join(flac_frames(samples, rate))


def ogg_crc(data):
    return crc(data, 0x04C11DB7, 32)


def ogg_page(packet, seq, granule, flags):
    segs = []
    n = len(packet)
    while n >= 255:
        segs.append(255)
        n -= 255
    segs.append(n)
    head = b"OggS" + bytes([0, flags]) + struct.pack("<qII", granule, 0x4D4F434F, seq) + b"\0\0\0\0"
    head += bytes([len(segs)]) + bytes(segs)
    page = bytearray(head + packet)
    page[22:26] = struct.pack("<I", ogg_crc(bytes(page)))
    return bytes(page)


def ogg_flac_bytes(samples, rate):
    """FLAC in Ogg (the Ogg FLAC mapping 1.0): no Vorbis encoder is at hand here."""
    info = flac_streaminfo(samples, rate)
    first = b"\x7fFLAC\x01\x00" + struct.pack(">H", 1) + b"fLaC" + bytes([0x00]) + len(info).to_bytes(3, "big") + info
    comment = b"\x04\x00\x00\x08" + struct.pack("<I", 0) + struct.pack("<I", 0)
    comment = bytes([0x84]) + (len(comment) - 4).to_bytes(3, "big") + comment[4:]
    pages = [ogg_page(first, 0, 0, 0x02), ogg_page(comment, 1, 0, 0)]
    frames = flac_frames(samples, rate)
    for i, f in enumerate(frames):
        granule = min((i + 1) * 256, len(samples))
        pages.append(ogg_page(f, 2 + i, granule, 0x04 if i == len(frames) - 1 else 0))
    return b"".join(pages)


def audio():
    pcm, rate, ch = pcm16(FIX / "beat2_scott_20s.wav", 0.05)
    out("audio", "seed-16k_mono_50ms.wav", wav_bytes(pcm, rate, ch, 2))
    pcm44, rate44, ch44 = pcm16(FIX / "beat2_scott_4s_44k_stereo.wav", 0.02)
    out("audio", "seed-44k_stereo_20ms.wav", wav_bytes(pcm44, rate44, ch44, 2))
    out("audio", "seed-16k_float_20ms.wav", float_wav(pcm[:640], rate, ch))
    eight = bytes(((s >> 8) + 128) & 0xFF for s in struct.unpack("<%dh" % (len(pcm) // 4), pcm[: len(pcm) // 2]))
    out("audio", "seed-16k_8bit.wav", wav_bytes(eight, rate, 1, 1))
    samples = list(struct.unpack("<%dh" % (len(pcm) // 2), pcm))
    out("audio", "seed-16k_mono_50ms.flac", flac_bytes(samples, rate))
    out("audio", "seed-16k_mono_50ms_flac.ogg", ogg_flac_bytes(samples[:512], rate))
    mp3 = (FIX / "beat2_scott_4s.mp3").read_bytes()
    out("audio", "seed-first_frames.mp3", mp3[:2600])
    copy_bad("audio", {".wav", ".mp3"})


# ------------------------------------------------------------------ rig


def glb(j, bin_):
    js = json.dumps(j, separators=(",", ":")).encode()
    js += b" " * (-len(js) % 4)
    bin_ += b"\0" * (-len(bin_) % 4)
    chunks = struct.pack("<I", len(js)) + b"JSON" + js
    if bin_:
        chunks += struct.pack("<I", len(bin_)) + b"BIN\0" + bin_
    return b"glTF" + struct.pack("<II", 2, 12 + len(chunks)) + chunks


def rig():
    b = (FIX / "rigs" / "RobotExpressive.glb").read_bytes()
    n = struct.unpack("<I", b[12:16])[0]
    j = json.loads(b[20 : 20 + n])
    binchunk = b[20 + n + 8 :]
    skin = j["skins"][0]
    acc = j["accessors"][skin["inverseBindMatrices"]]
    view = j["bufferViews"][acc["bufferView"]]
    off = view.get("byteOffset", 0) + acc.get("byteOffset", 0)
    ibm = binchunk[off : off + acc["count"] * 64]
    nodes = []
    for node in j["nodes"]:
        node = {k: v for k, v in node.items() if k not in ("mesh", "skin")}
        nodes.append(node)
    # One triangle bound to the skin, so the rig keeps a skinned mesh.
    tri = struct.pack("<9f", 0, 0, 0, 0.1, 0, 0, 0, 0.1, 0)
    joints = struct.pack("<12H", *([0, 0, 0, 0] * 3))
    weights = struct.pack("<12f", *([1, 0, 0, 0] * 3))
    bin_ = ibm + tri + joints + weights
    views = [
        {"buffer": 0, "byteOffset": 0, "byteLength": len(ibm)},
        {"buffer": 0, "byteOffset": len(ibm), "byteLength": 36},
        {"buffer": 0, "byteOffset": len(ibm) + 36, "byteLength": 24},
        {"buffer": 0, "byteOffset": len(ibm) + 60, "byteLength": 48},
    ]
    accessors = [
        {"bufferView": 0, "componentType": 5126, "count": acc["count"], "type": "MAT4"},
        {"bufferView": 1, "componentType": 5126, "count": 3, "type": "VEC3", "min": [0, 0, 0], "max": [0.1, 0.1, 0]},
        {"bufferView": 2, "componentType": 5123, "count": 3, "type": "VEC4"},
        {"bufferView": 3, "componentType": 5126, "count": 3, "type": "VEC4"},
    ]
    nodes.append({"name": "Body", "mesh": 0, "skin": 0})
    scene_nodes = list(j["scenes"][0]["nodes"]) + [len(nodes) - 1]
    small = {
        "asset": j["asset"],
        "scene": 0,
        "scenes": [{"nodes": scene_nodes}],
        "nodes": nodes,
        "meshes": [{"primitives": [{"attributes": {"POSITION": 1, "JOINTS_0": 2, "WEIGHTS_0": 3}}]}],
        "skins": [{"inverseBindMatrices": 0, "joints": skin["joints"], "skeleton": skin.get("skeleton", 0)}],
        "accessors": accessors,
        "bufferViews": views,
        "buffers": [{"byteLength": len(bin_) + (-len(bin_) % 4)}],
    }
    out("rig", "seed-robot_skeleton.glb", glb(small, bin_))
    # The same rig with one animation channel, which the export strips.
    anim = dict(small)
    times = struct.pack("<2f", 0, 1)
    rots = struct.pack("<8f", 0, 0, 0, 1, 0, 0, 0.7071, 0.7071)
    bin2 = bin_ + times + rots
    anim["bufferViews"] = views + [
        {"buffer": 0, "byteOffset": len(bin_), "byteLength": 8},
        {"buffer": 0, "byteOffset": len(bin_) + 8, "byteLength": 32},
    ]
    anim["accessors"] = accessors + [
        {"bufferView": 4, "componentType": 5126, "count": 2, "type": "SCALAR", "min": [0], "max": [1]},
        {"bufferView": 5, "componentType": 5126, "count": 2, "type": "VEC4"},
    ]
    hips = next(i for i, n in enumerate(nodes) if n.get("name") == "Hips")
    anim["animations"] = [
        {
            "name": "wave",
            "samplers": [{"input": 4, "output": 5}],
            "channels": [{"sampler": 0, "target": {"node": hips, "path": "rotation"}}],
        }
    ]
    anim["buffers"] = [{"byteLength": len(bin2) + (-len(bin2) % 4)}]
    out("rig", "seed-robot_one_animation.glb", glb(anim, bin2))
    copy_bad("rig", {".glb"})
    # rig_mutate (mutated through its JSON, not its bytes): the same rigs without the
    # exporter's per-node extras and with 6-digit node transforms, so each execution
    # parses a third of the JSON.
    def short(v):
        if isinstance(v, float):
            return float("%.6g" % v)
        if isinstance(v, list):
            return [short(x) for x in v]
        if isinstance(v, dict):
            return {k: short(x) for k, x in v.items()}
        return v

    for name, doc, data in [("seed-robot_skeleton.glb", small, bin_), ("seed-robot_one_animation.glb", anim, bin2)]:
        lean = dict(doc)
        lean["nodes"] = [short({k: v for k, v in n.items() if k != "extras"}) for n in doc["nodes"]]
        out("rig_mutate", name, glb(lean, data))


if __name__ == "__main__":
    # Seeds are rewritten; inputs the fuzzer added (named by their hash) stay.
    for t in ["bvh", "npz", "npy", "audio", "rig", "rig_mutate"]:
        for f in (OUT / t).glob("*") if (OUT / t).exists() else []:
            if f.name.startswith(("seed-", "bad-")):
                f.unlink()
    bvh()
    npz()
    audio()
    rig()
    for d in sorted(OUT.iterdir()):
        files = list(d.iterdir())
        print(d.name, len(files), sum(f.stat().st_size for f in files))
