#!/usr/bin/env python3
"""Float64 NumPy re-implementation of Silero VAD v6 (16 kHz) for checking the Rust port.

The architecture is exactly that of silero_vad/tinygrad_model.py (silero-vad 6.2.3 wheel):

    x [576] --right pad 64--> [640] --stft_conv (258x1x256, stride 128, no bias)--> [258, 4]
    magnitude sqrt(re^2 + im^2) of channels [:129] / [129:]              -> [129, 4]
    conv1 (k3 p1 s1) relu -> conv2 (k3 p1 s2) relu -> conv3 (k3 p1 s2) relu
    -> conv4 (k3 p1 s1) relu                                               -> [128, 1]
    LSTMCell(128, 128) (PyTorch gate order i, f, g, o; bias_ih + bias_hh), state carried
    relu(h) -> final_conv (1x1) -> sigmoid -> mean over time               -> probability

Chunking as in the tinygrad docstring: the 16 kHz audio is zero-padded at the end to a
multiple of 512 samples, 64 zero samples are prepended, and chunk i is samples
[i*512, i*512 + 576) of that padded signal (64 samples of context + 512 new samples);
LSTM state (h, c) starts at zero and is carried from chunk to chunk. One probability per
chunk (32 ms).

Weights come either from the safetensors file the Rust port uses
(models/silero_vad/silero_vad_16k.safetensors) or from the initializers of the ONNX file
silero_vad/data/silero_vad_16k_op15.onnx (model.stft.forward_basis_buffer,
model.encoder.{0..3}.reparam_conv.*, model.decoder.rnn.*, model.decoder.decoder.2.*).
The two sets of weights are NOT equal, so the ONNX-weights variant is only used to find out
which right padding of each chunk ('reflect' as in tinygrad_model.py, or 'zeros') makes
this NumPy code reproduce onnxruntime; that padding is then used for the reference.

Run from the repository root (needs numpy, safetensors; onnx + onnxruntime for the checks):
    python3 -m venv /tmp/vadenv && /tmp/vadenv/bin/pip install numpy onnx onnxruntime safetensors
    unzip -o silero_vad-6.2.3-py3-none-any.whl 'silero_vad/*' -d /tmp/svad
    /tmp/vadenv/bin/python scripts/silero_reference.py            # padding check + JSON
    /tmp/vadenv/bin/python scripts/silero_reference.py --quality  # also segment quality check

Commands:
    (default)        compare NumPy(ONNX weights) with onnxruntime for both paddings, then
                     write tests/fixtures/silero_reference.json (NumPy + safetensors, with
                     the padding that matched onnxruntime best) for tests/fixtures/beat2_scott_20s.wav
    --quality        additionally run onnxruntime and NumPy+safetensors over the full clip
                     ../shared/data/beat2/2_scott_0_1_1.wav and score speech segments against
                     the "words" tier of its TextGrid
Options: --onnx PATH (default /tmp/svad/silero_vad/data/silero_vad_16k_op15.onnx),
         --weights PATH, --out PATH.
"""
import argparse
import json
import re
import struct
import wave
from pathlib import Path

import numpy as np

AUDIO = "tests/fixtures/beat2_scott_20s.wav"
WEIGHTS = "models/silero_vad/silero_vad_16k.safetensors"
ONNX = "/tmp/svad/silero_vad/data/silero_vad_16k_op15.onnx"
OUT = "tests/fixtures/silero_reference.json"
FULL_WAV = "../shared/data/beat2/2_scott_0_1_1.wav"
FULL_TEXTGRID = "../shared/data/beat2/2_scott_0_1_1.TextGrid"
SR = 16000
CHUNK = 512
CONTEXT = 64
RIGHT_PAD = 64
CUTOFF = 129

ONNX_NAMES = {
    "stft_conv.weight": "model.stft.forward_basis_buffer",
    "conv1.weight": "model.encoder.0.reparam_conv.weight",
    "conv1.bias": "model.encoder.0.reparam_conv.bias",
    "conv2.weight": "model.encoder.1.reparam_conv.weight",
    "conv2.bias": "model.encoder.1.reparam_conv.bias",
    "conv3.weight": "model.encoder.2.reparam_conv.weight",
    "conv3.bias": "model.encoder.2.reparam_conv.bias",
    "conv4.weight": "model.encoder.3.reparam_conv.weight",
    "conv4.bias": "model.encoder.3.reparam_conv.bias",
    "lstm_cell.weight_ih": "model.decoder.rnn.weight_ih",
    "lstm_cell.weight_hh": "model.decoder.rnn.weight_hh",
    "lstm_cell.bias_ih": "model.decoder.rnn.bias_ih",
    "lstm_cell.bias_hh": "model.decoder.rnn.bias_hh",
    "final_conv.weight": "model.decoder.decoder.2.weight",
    "final_conv.bias": "model.decoder.decoder.2.bias",
}


# ----------------------------------------------------------------------------- weights

def load_safetensors(path):
    from safetensors.numpy import load_file
    d = load_file(str(path))
    return {k: d[k].astype(np.float64) for k in ONNX_NAMES}


def load_onnx_weights(path):
    import onnx
    from onnx import numpy_helper
    inits = {i.name: numpy_helper.to_array(i) for i in onnx.load(str(path)).graph.initializer}
    return {k: inits[v].astype(np.float64) for k, v in ONNX_NAMES.items()}


# ----------------------------------------------------------------------------- model

def conv1d(x, w, b=None, stride=1, padding=0):
    """x [N, C, L], w [O, C, K] -> [N, O, Lout] (PyTorch Conv1d, zero padding)."""
    if padding:
        x = np.pad(x, ((0, 0), (0, 0), (padding, padding)))
    k = w.shape[2]
    win = np.lib.stride_tricks.sliding_window_view(x, k, axis=2)[:, :, ::stride, :]
    y = np.einsum("nclk,ock->nol", win, w)
    if b is not None:
        y = y + b[None, :, None]
    return y


def relu(x):
    return np.maximum(x, 0.0)


def sigmoid(x):
    return 1.0 / (1.0 + np.exp(-x))


def chunks(audio):
    """[T] -> [n, 576]: zero-pad to a multiple of 512, prepend 64 zeros, window."""
    audio = np.asarray(audio, np.float64)
    if len(audio) % CHUNK:
        audio = np.concatenate([audio, np.zeros(CHUNK - len(audio) % CHUNK)])
    audio = np.concatenate([np.zeros(CONTEXT), audio])
    n = (len(audio) - CONTEXT) // CHUNK
    return np.stack([audio[i * CHUNK:i * CHUNK + CHUNK + CONTEXT] for i in range(n)])


def encoder(w, x, padding):
    """x [n, 576] -> [n, 128] (everything before the LSTM; no state, so batched)."""
    mode = {"reflect": "reflect", "zeros": "constant"}[padding]
    x = np.pad(x, ((0, 0), (0, RIGHT_PAD)), mode=mode)[:, None, :]
    x = conv1d(x, w["stft_conv.weight"], stride=128)
    x = np.sqrt(x[:, :CUTOFF, :] ** 2 + x[:, CUTOFF:, :] ** 2)
    x = relu(conv1d(x, w["conv1.weight"], w["conv1.bias"], 1, 1))
    x = relu(conv1d(x, w["conv2.weight"], w["conv2.bias"], 2, 1))
    x = relu(conv1d(x, w["conv3.weight"], w["conv3.bias"], 2, 1))
    x = relu(conv1d(x, w["conv4.weight"], w["conv4.bias"], 1, 1))
    assert x.shape[2] == 1, x.shape
    return x[:, :, 0]


def numpy_probabilities(w, audio, padding):
    feats = encoder(w, chunks(audio), padding)
    wih, whh = w["lstm_cell.weight_ih"], w["lstm_cell.weight_hh"]
    bias = w["lstm_cell.bias_ih"] + w["lstm_cell.bias_hh"]
    fw, fb = w["final_conv.weight"][0, :, 0], w["final_conv.bias"][0]
    h = np.zeros(128)
    c = np.zeros(128)
    probs = []
    for f in feats:
        g = wih @ f + whh @ h + bias
        i, fg, gg, o = sigmoid(g[:128]), sigmoid(g[128:256]), np.tanh(g[256:384]), sigmoid(g[384:])
        c = fg * c + i * gg
        h = o * np.tanh(c)
        probs.append(float(sigmoid(fw @ relu(h) + fb)))  # mean over a single time step
    return np.array(probs)


def onnx_probabilities(model_path, audio):
    """onnxruntime, fed as silero_vad.utils_vad.OnnxWrapper does (float32)."""
    import onnxruntime as ort
    opts = ort.SessionOptions()
    opts.inter_op_num_threads = 1
    opts.intra_op_num_threads = 1
    sess = ort.InferenceSession(str(model_path), sess_options=opts,
                                providers=["CPUExecutionProvider"])
    x = chunks(audio).astype(np.float32)
    state = np.zeros((2, 1, 128), np.float32)
    sr = np.array(SR, dtype=np.int64)
    probs = []
    for row in x:
        out, state = sess.run(None, {"input": row[None, :], "state": state, "sr": sr})
        probs.append(float(out[0, 0]))
    return np.array(probs)


# ----------------------------------------------------------------------------- audio

def read_wav(path):
    """Mono 16-bit PCM (int16 / 32768) or IEEE float32 WAV, parsed by walking RIFF chunks
    (Python's wave module rejects format 3)."""
    data = Path(path).read_bytes()
    assert data[:4] == b"RIFF" and data[8:12] == b"WAVE", path
    pos, fmt, samples = 12, None, None
    while pos + 8 <= len(data):
        cid, size = data[pos:pos + 4], struct.unpack("<I", data[pos + 4:pos + 8])[0]
        body = data[pos + 8:pos + 8 + size]
        if cid == b"fmt ":
            fmt = struct.unpack("<HHIIHH", body[:16])
        elif cid == b"data":
            samples = body
        pos += 8 + size + (size & 1)
    tag, channels, rate, _, _, bits = fmt
    assert channels == 1 and rate == SR, f"{path}: {channels} ch, {rate} Hz"
    if tag == 3 and bits == 32:
        return np.frombuffer(samples, dtype="<f4").astype(np.float32)
    if tag == 1 and bits == 16:
        return np.frombuffer(samples, dtype="<i2").astype(np.float32) / 32768.0
    raise ValueError(f"{path}: unsupported format tag {tag}, {bits} bits")


# ----------------------------------------------------------------------------- segments

def segments(probs, duration, threshold=0.5, neg_threshold=0.35, min_silence=0.1,
             min_speech=0.25, pad=0.03):
    """Speech segments (s) from per-chunk probabilities (chunk i starts at i * 32 ms).
    Speech starts at the first chunk with p >= threshold; in speech, a silence starts at the
    first chunk with p < neg_threshold (p >= threshold cancels it) and the segment ends at
    the silence start once (t_chunk + 0.032 - silence_start) >= min_silence. Segments
    shorter than min_speech are dropped; the rest are padded by `pad` and merged."""
    dt = CHUNK / SR
    segs, start, sil = [], None, None
    for i, p in enumerate(probs):
        t = i * dt
        if start is None:
            if p >= threshold:
                start, sil = t, None
            continue
        if p >= threshold:
            sil = None
        elif p < neg_threshold:
            if sil is None:
                sil = t
            if t + dt - sil >= min_silence - 1e-9:
                segs.append((start, sil))
                start, sil = None, None
    if start is not None:
        segs.append((start, duration))
    segs = [(a, b) for a, b in segs if b - a >= min_speech - 1e-9]
    merged = []
    for a, b in segs:
        a, b = max(0.0, a - pad), min(duration, b + pad)
        if merged and a <= merged[-1][1]:
            merged[-1] = (merged[-1][0], max(merged[-1][1], b))
        else:
            merged.append((a, b))
    return merged


def read_textgrid_words(path):
    """Intervals (xmin, xmax, text) of the tier named "words" of a long-format TextGrid."""
    text = Path(path).read_text()
    tiers = re.split(r'\n\s*item \[\d+\]:', text)
    for tier in tiers[1:]:
        if re.search(r'name = "words"', tier):
            return [(float(a), float(b), t) for a, b, t in re.findall(
                r'xmin = ([\d.eE+-]+)\s*\n\s*xmax = ([\d.eE+-]+)\s*\n\s*text = "(.*)"', tier)]
    raise ValueError(f"{path}: no 'words' tier")


def overlap(intervals, segs):
    return sum(max(0.0, min(b, d) - max(a, c)) for a, b in intervals for c, d in segs)


def coverage(intervals, segs):
    words = [(a, b) for a, b, t in intervals if t.strip()]
    silence = [(a, b) for a, b, t in intervals if not t.strip()]
    return (overlap(words, segs) / sum(b - a for a, b in words),
            overlap(silence, segs) / sum(b - a for a, b in silence))


# ----------------------------------------------------------------------------- main

def padding_check(onnx_path, audio):
    ref = onnx_probabilities(onnx_path, audio)
    w = load_onnx_weights(onnx_path)
    diffs = {}
    for padding in ("reflect", "zeros"):
        diffs[padding] = float(np.max(np.abs(numpy_probabilities(w, audio, padding) - ref)))
        print(f"NumPy(ONNX weights, right pad {padding!r}) vs onnxruntime "
              f"{Path(onnx_path).name}: max abs diff {diffs[padding]:.3g} over {len(ref)} chunks")
    best = min(diffs, key=diffs.get)
    print(f"-> padding {best!r} reproduces onnxruntime")
    return best, ref


def quality(onnx_path, weights, padding):
    audio = read_wav(FULL_WAV)
    duration = len(audio) / SR
    words = read_textgrid_words(FULL_TEXTGRID)
    runs = {
        "onnxruntime " + Path(onnx_path).name: onnx_probabilities(onnx_path, audio),
        "NumPy + safetensors (" + padding + ")": numpy_probabilities(weights, audio, padding),
    }
    print(f"\nquality on {FULL_WAV} ({duration:.2f} s)")
    for name, probs in runs.items():
        print(f"{name}: {len(probs)} chunks, {np.mean(probs >= 0.5):.3f} with p >= 0.5")
        for label, kw in (("default (min-silence 100 ms, pad 30 ms)", {}),
                          ("no padding", {"pad": 0.0}),
                          ("min-silence 50 ms", {"min_silence": 0.05})):
            segs = segments(probs, duration, **kw)
            wc, sc = coverage(words, segs)
            print(f"  {label:42s} words covered {wc:.3f}, silence covered {sc:.3f}, "
                  f"{len(segs)} segments")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--onnx", default=ONNX)
    ap.add_argument("--weights", default=WEIGHTS)
    ap.add_argument("--out", default=OUT)
    ap.add_argument("--quality", action="store_true")
    args = ap.parse_args()

    audio = read_wav(AUDIO)
    padding, onnx_ref = padding_check(args.onnx, audio)

    weights = load_safetensors(args.weights)
    probs = numpy_probabilities(weights, audio, padding)
    print(f"NumPy(safetensors) vs onnxruntime: max abs diff "
          f"{np.max(np.abs(probs - onnx_ref)):.3g} (different weights)")
    doc = {
        "model": "silero-vad 6.2.3 silero_vad_16k.safetensors, float64 NumPy "
                 "re-implementation (scripts/silero_reference.py)",
        "padding": padding,
        "audio": AUDIO,
        "chunk_samples": CHUNK,
        "context_samples": CONTEXT,
        "probabilities": [round(float(p), 6) for p in probs],
    }
    Path(args.out).write_text(json.dumps(doc, indent=1) + "\n")
    print(f"{len(probs)} chunks, {int(np.sum(probs > 0.5))} with prob > 0.5 -> {args.out}")

    if args.quality:
        quality(args.onnx, weights, padding)


if __name__ == "__main__":
    main()
