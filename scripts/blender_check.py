"""Imports MOCO Studio's GLB and BVH exports into Blender (headless) and checks them
against the values our exporter computed: bone count, frame count, and one joint's world
position at one frame, within a tolerance (1 cm).

Usage (tests/export.rs writes EXPECTED.json next to the files):
    blender -b --factory-startup --python-exit-code 1 \
        --python scripts/blender_check.py -- EXPECTED.json

EXPECTED.json: {"fps": 30, "frames": N, "bones": 55, "joint": "left_wrist", "frame": k,
"position": [x, y, z] (our Z-up world, metres), "tolerance_m": 0.01,
"files": ["take.glb", "take.bvh"] (relative to the JSON)}.

Blender's world is Z up like ours; its glTF importer turns glTF's Y up into Z up and
the BVH importer (forward -Z, up Y) does the same for our Y-up BVH, so positions compare
directly. Prints one line `BLENDER_CHECK {json}` per file and exits 1 on any failure.
"""

import builtins
import json
import os
import sys

import bpy


def _patch_bvh_importer():
    """Blender 3.4's BVH importer opens files with mode 'rU', which Python 3.11 (Debian's
    Blender runs on the system Python) rejects; give it the same file in mode 'r'."""
    import io_anim_bvh.import_bvh as import_bvh

    def open_without_u(file, mode="r", *args, **kwargs):
        return builtins.open(file, mode.replace("U", ""), *args, **kwargs)

    import_bvh.open = open_without_u


def fail(message):
    print("BLENDER_CHECK_FAILED " + message)
    sys.exit(1)


def clear_scene():
    for obj in list(bpy.data.objects):
        bpy.data.objects.remove(obj, do_unlink=True)
    for action in list(bpy.data.actions):
        bpy.data.actions.remove(action)


def the_armature():
    arms = [o for o in bpy.data.objects if o.type == "ARMATURE"]
    if len(arms) != 1:
        fail("expected one armature, found %d" % len(arms))
    return arms[0]


def key_count(arm, bone):
    action = arm.animation_data.action if arm.animation_data else None
    if action is None:
        fail("the armature has no action")
    counts = [
        len(fc.keyframe_points)
        for fc in action.fcurves
        if fc.data_path.startswith('pose.bones["%s"]' % bone)
    ]
    if not counts:
        fail("no animation curves on bone %s" % bone)
    return max(counts), action


def check(path, expected, kind):
    clear_scene()
    scene = bpy.context.scene
    scene.render.fps = int(round(expected["fps"]))
    scene.render.fps_base = 1.0
    if kind == "glb":
        bpy.ops.import_scene.gltf(filepath=path, import_shading="SMOOTH")
        # Keys sit at time × fps: frame k of the take is Blender frame k.
        first_frame = 0
    else:
        _patch_bvh_importer()
        bpy.ops.import_anim.bvh(
            filepath=path,
            global_scale=0.01,  # centimetres → metres
            frame_start=1,
            use_fps_scale=False,
            update_scene_fps=False,
            update_scene_duration=True,
            rotate_mode="NATIVE",
            axis_forward="-Z",
            axis_up="Y",
        )
        first_frame = 1
    arm = the_armature()
    bones = len(arm.data.bones)
    frames, action = key_count(arm, "pelvis")
    scene.frame_set(first_frame + expected["frame"])
    bpy.context.view_layer.update()
    pbone = arm.pose.bones.get(expected["joint"])
    if pbone is None:
        fail("%s: no bone %s" % (path, expected["joint"]))
    got = arm.matrix_world @ pbone.head
    want = expected["position"]
    err = sum((got[i] - want[i]) ** 2 for i in range(3)) ** 0.5
    meshes = [o for o in bpy.data.objects if o.type == "MESH"]
    report = {
        "file": os.path.basename(path),
        "blender": bpy.app.version_string,
        "bones": bones,
        "frames": frames,
        "action_frame_range": list(action.frame_range),
        "meshes": len(meshes),
        "joint": expected["joint"],
        "frame": expected["frame"],
        "position": [round(got[i], 5) for i in range(3)],
        "expected": want,
        "error_m": err,
    }
    print("BLENDER_CHECK " + json.dumps(report))
    problems = []
    if bones != expected["bones"]:
        problems.append("bone count %d, expected %d" % (bones, expected["bones"]))
    if frames != expected["frames"]:
        problems.append("frame count %d, expected %d" % (frames, expected["frames"]))
    if not err <= expected["tolerance_m"]:
        problems.append(
            "%s at frame %d is %.4f m from ours" % (expected["joint"], expected["frame"], err)
        )
    if problems:
        fail("%s: %s" % (path, "; ".join(problems)))


def main():
    argv = sys.argv[sys.argv.index("--") + 1 :] if "--" in sys.argv else []
    if len(argv) != 1:
        fail("usage: blender -b --python scripts/blender_check.py -- EXPECTED.json")
    with open(argv[0]) as f:
        expected = json.load(f)
    base = os.path.dirname(os.path.abspath(argv[0]))
    for name in expected["files"]:
        path = os.path.join(base, name)
        kind = "bvh" if name.lower().endswith(".bvh") else "glb"
        check(path, expected, kind)
    print("BLENDER_CHECK_OK")


main()
