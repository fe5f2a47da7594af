"""Chains a looped MOCO Studio GLB three times in Blender (headless) and measures the
joins: does the character pop where one cycle hands over to the next?

Usage:
    blender -b --factory-startup --python-exit-code 1 \
        --python scripts/blender_loop_chain.py -- LOOP.glb [OUT.json]

A loop's last key is its first pose moved on the floor (root offset and turn kept, the
way game engines accumulate root motion). Blender's Cycles modifier can offset locations
but not rotations, so the chain is built as an animator would for root motion: three
linked copies of the imported armature (one action), copy k placed with the loop's floor
transform applied k times and playing cycle k. Every bone's world position then comes
from Blender's own pose evaluation.

Checks (exit 1 on failure):
- every bone's local rotation and location keys (root bone's excepted) are equal at the
  first and last key;
- at each join, the last key of cycle k and the first of cycle k+1 coincide (< 1 cm);
- no pop (body bones, fingers left out): the largest per-frame bone speed change (second difference) at the joins is no
  larger than 1.5x the 99th percentile inside the cycles, and the per-frame step across a
  join no larger than the largest step inside a cycle.
Prints `BLENDER_LOOP {json}`.
"""

import json
import sys

import bpy
from mathutils import Matrix

FPS = 30
FINGERS = ("thumb", "index", "middle", "ring", "pinky")


def fail(message):
    print("BLENDER_LOOP_FAILED " + message)
    sys.exit(1)


def main():
    argv = sys.argv[sys.argv.index("--") + 1 :]
    if not argv:
        fail("usage: ... -- LOOP.glb [OUT.json]")
    path = argv[0]
    for obj in list(bpy.data.objects):
        bpy.data.objects.remove(obj, do_unlink=True)
    scene = bpy.context.scene
    scene.render.fps = FPS
    scene.render.fps_base = 1.0
    bpy.ops.import_scene.gltf(filepath=path, import_shading="SMOOTH")
    arms = [o for o in bpy.data.objects if o.type == "ARMATURE"]
    if len(arms) != 1:
        fail("expected one armature, found %d" % len(arms))
    arm = arms[0]
    action = arm.animation_data.action if arm.animation_data else None
    if action is None:
        fail("the armature has no action")
    keys = max(len(fc.keyframe_points) for fc in action.fcurves)
    period = keys - 1
    if period < 2:
        fail("too few keys (%d) to loop" % keys)
    root = arm.pose.bones[0].name
    for b in arm.pose.bones:
        if b.parent is None:
            root = b.name
            break

    # First and last keys of every non-root channel hold the same pose.
    worst_key_gap = 0.0
    for fc in action.fcurves:
        if fc.data_path.startswith('pose.bones["%s"]' % root):
            continue
        k = fc.keyframe_points
        worst_key_gap = max(worst_key_gap, abs(k[0].co[1] - k[-1].co[1]))
    if worst_key_gap > 1e-5:
        fail("first and last keys differ by %.2e on a non-root channel" % worst_key_gap)

    def world_root(frame):
        scene.frame_set(frame)
        return arm.matrix_world @ arm.pose.bones[root].matrix

    # The loop's floor transform: the last key's root is the first's moved by it.
    step = world_root(period) @ world_root(0).inverted()
    loc, rot, _ = step.decompose()
    tilt = rot.to_euler("XYZ")
    if abs(tilt.x) > 1e-3 or abs(tilt.y) > 1e-3:
        fail("the loop's wrap transform tilts the body (%.4f, %.4f rad)" % (tilt.x, tilt.y))

    copies = [arm]
    for k in (1, 2):
        c = arm.copy()
        scene.collection.objects.link(c)
        copies.append(c)
    placement = Matrix.Identity(4)
    for c in copies:
        c.matrix_world = placement @ arm.matrix_world
        placement = step @ placement
    bpy.context.view_layer.update()

    # Global frame g plays cycle min(g // period, 2) at its local frame.
    positions = []
    duplicate_gaps = []
    for f in range(period + 1):
        scene.frame_set(f)
        per_copy = [[(c.matrix_world @ pb.head).copy() for pb in c.pose.bones] for c in copies]
        positions.append(per_copy)
    chain = []
    for g in range(3 * period + 1):
        k = min(g // period, 2)
        chain.append(positions[g - k * period][k])
    for k in (1, 2):
        a = positions[period][k - 1]
        b = positions[0][k]
        duplicate_gaps.append(max((p - q).length for p, q in zip(a, b)))

    # The body's bones: finger tips flick by themselves and would set every threshold.
    names = [pb.name for pb in arm.pose.bones]
    body = [j for j, n in enumerate(names) if not any(f in n for f in FINGERS)]

    def step_len(g):
        return max((chain[g + 1][j] - chain[g][j]).length for j in body)

    def accel(g):
        return max((chain[g + 1][j] - 2 * chain[g][j] + chain[g - 1][j]).length for j in body)

    joins = [period, 2 * period]
    # Around a join the chain goes ... P-1 (cycle k-1), P == 0 (cycle k), 1 ...
    join_frames = {g + d for g in joins for d in (-1, 0, 1)}
    inside_acc = sorted(accel(g) for g in range(1, 3 * period) if g not in join_frames)
    inside_steps = [step_len(g) for g in range(3 * period) if g not in join_frames and g + 1 not in join_frames]
    p99 = inside_acc[int(0.99 * (len(inside_acc) - 1))]
    join_acc = max(accel(g) for g in join_frames if 0 < g < 3 * period)
    join_step = max(step_len(g) for g in join_frames if g < 3 * period)
    result = {
        "file": path,
        "keys": keys,
        "period_frames": period,
        "fps": FPS,
        "bones": len(arm.pose.bones),
        "bones_measured": len(body),
        "wrap_shift_m": [round(loc.x, 4), round(loc.y, 4)],
        "wrap_turn_deg": round(tilt.z * 57.29578, 2),
        "first_last_key_max_diff": worst_key_gap,
        "join_duplicate_gap_m": [round(x, 6) for x in duplicate_gaps],
        "join_max_accel_m_per_frame2": round(join_acc, 5),
        "inside_p99_accel_m_per_frame2": round(p99, 5),
        "join_max_step_m": round(join_step, 5),
        "inside_max_step_m": round(max(inside_steps), 5),
    }
    print("BLENDER_LOOP " + json.dumps(result))
    if len(argv) > 1:
        with open(argv[1] + ".tmp", "w") as f:
            json.dump(result, f, indent=2)
        import os

        os.replace(argv[1] + ".tmp", argv[1])
    if max(duplicate_gaps) > 0.01:
        fail("cycle k's last key and cycle k+1's first are %.3f m apart" % max(duplicate_gaps))
    if join_acc > 1.5 * p99:
        fail("pop at a join: acceleration %.4f vs %.4f (p99 inside)" % (join_acc, p99))
    if join_step > max(inside_steps):
        fail("pop at a join: step %.4f m vs %.4f m inside" % (join_step, max(inside_steps)))


main()
