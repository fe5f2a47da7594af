#!/usr/bin/env python3
"""Cuts a span out of a BVH file (for test fixtures): the header, frame 0 (the CMU
conversion's T-pose, which the importer drops) and the frames from START to END seconds.

Usage: python3 scripts/cut_bvh.py IN.bvh OUT.bvh START_SECS END_SECS   (END 0: to the end)
"""
import sys


def main():
    src, dst, start, end = sys.argv[1], sys.argv[2], float(sys.argv[3]), float(sys.argv[4])
    lines = open(src, encoding="utf-8").read().splitlines()
    m = next(i for i, l in enumerate(lines) if l.strip() == "MOTION")
    frame_time = float(lines[m + 2].split(":")[1])
    frames = lines[m + 3:]
    a = max(1, int(round(start / frame_time)) + 1)
    b = len(frames) if end <= 0 else min(len(frames), int(round(end / frame_time)) + 1)
    kept = [frames[0]] + frames[a:b]
    out = lines[: m + 1] + [f"Frames: {len(kept)}", lines[m + 2]] + kept
    open(dst, "w", encoding="utf-8").write("\n".join(out) + "\n")


if __name__ == "__main__":
    main()
