"""Imports a MOCO Studio GLB of the default human into Blender (headless) and checks its
face: the ARKit shape keys are there by name and their values are animated.

Usage:
    blender -b --factory-startup --python-exit-code 1 \
        --python scripts/blender_face_check.py -- TAKE.glb [SHAPE=MIN_PEAK ...]

Prints `BLENDER_FACE {json}` (the shape keys, each one's number of keyframes and the
largest value it reaches over the animation) and exits 1 when a shape key is missing,
has no animation, or (for each SHAPE=MIN_PEAK given) never reaches MIN_PEAK.
"""

import json
import sys

import bpy
import numpy

# Blender 3.4's glTF importer uses `numpy.bool`, which NumPy 1.24+ (Debian's) removed.
if not hasattr(numpy, "bool"):
    numpy.bool = bool

NAMES = [
    "jawOpen", "mouthClose", "mouthFunnel", "mouthPucker", "mouthSmileLeft",
    "mouthSmileRight", "mouthPressLeft", "mouthPressRight", "eyeBlinkLeft", "eyeBlinkRight",
]


def fail(message):
    print("BLENDER_FACE_FAILED " + message)
    sys.exit(1)


def main():
    args = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else []
    if not args:
        fail("usage: -- TAKE.glb [SHAPE=MIN_PEAK ...]")
    for obj in list(bpy.data.objects):
        bpy.data.objects.remove(obj, do_unlink=True)
    bpy.ops.import_scene.gltf(filepath=args[0])
    meshes = [o for o in bpy.data.objects if o.type == "MESH" and o.data.shape_keys]
    if not meshes:
        fail("no mesh with shape keys in " + args[0])
    keys = meshes[0].data.shape_keys
    names = [k.name for k in keys.key_blocks]
    missing = [n for n in NAMES if n not in names]
    if missing:
        fail("shape keys missing: %s (have %s)" % (missing, names))
    action = keys.animation_data.action if keys.animation_data else None
    if action is None:
        fail("the shape keys have no animation")
    report = {"mesh": meshes[0].name, "shape_keys": names[1:], "curves": {}}
    for fc in action.fcurves:
        # data_path is key_blocks["jawOpen"].value
        name = fc.data_path.split('"')[1] if '"' in fc.data_path else fc.data_path
        values = [p.co[1] for p in fc.keyframe_points]
        report["curves"][name] = {
            "keyframes": len(values),
            "max": round(max(values), 4) if values else None,
            "mean": round(sum(values) / len(values), 4) if values else None,
        }
    # Values as the scene plays (evaluated, not just stored).
    scene = bpy.context.scene
    peak = {n: 0.0 for n in NAMES}
    frame_start, frame_end = int(action.frame_range[0]), int(action.frame_range[1])
    for f in range(frame_start, frame_end + 1):
        scene.frame_set(f)
        for n in NAMES:
            peak[n] = max(peak[n], keys.key_blocks[n].value)
    report["evaluated_peak"] = {n: round(v, 4) for n, v in peak.items()}
    report["frames"] = [frame_start, frame_end]
    print("BLENDER_FACE " + json.dumps(report))
    for n in NAMES:
        if n not in report["curves"] or report["curves"][n]["keyframes"] < 2:
            fail("shape key %s is not animated" % n)
    for a in args[1:]:
        name, want = a.split("=")
        if peak.get(name, 0.0) < float(want):
            fail("%s peaks at %.3f < %s" % (name, peak.get(name, 0.0), want))


main()
