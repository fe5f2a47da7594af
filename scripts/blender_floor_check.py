"""Where a rig's feet stand, as Blender draws them: imports GLBs headless and reports, per
frame asked for, the lowest vertex of each foot of the deformed mesh (the depsgraph's
evaluated mesh, skinned or parented to a foot bone), along Blender's Z (glTF's Y up), in
the file's units (glTF metres). The rig's floor comes from where its feet rest: in the
rest pose of its own file, or over one of its own clips (RobotExpressive's `Idle`).

Usage (tests/rig_floor.rs writes SPEC.json; by hand too):
    blender -b --factory-startup --python-exit-code 1 \
        --python scripts/blender_floor_check.py -- SPEC.json OUT.json

SPEC.json: {"fps": 30, "rigs": [{"name": "robot",
    "feet": {"left": ["FootL"], "right": ["FootR"]},   # foot bones; their children count
    "floor": {"path": "RobotExpressive.glb", "action": "Idle", "frames": 12},
                                   # "action": null or absent: the file's rest pose
    "take": {"path": "robot_take.glb", "frames": [0, 5, 9]}}]}
OUT.json: {"rigs": [{"name", "floor_m", "floor_range_m", "frames": [...],
    "lowest_m": [[left, right], ...], "vertices": [left, right]}]}
Prints `BLENDER_FLOOR {json}` per rig and exits 1 on any failure.
"""

import json
import sys

import bpy
import numpy as np


def fail(message):
    print("BLENDER_FLOOR_FAILED " + message)
    sys.exit(1)


def clear_scene():
    for obj in list(bpy.data.objects):
        bpy.data.objects.remove(obj, do_unlink=True)
    for coll in (bpy.data.actions, bpy.data.meshes, bpy.data.armatures):
        for item in list(coll):
            coll.remove(item)


def import_glb(path, fps, node_rest=False):
    """Imports `path`; with `node_rest`, Blender's rest pose is the file's node transforms
    (not the bind pose its importer otherwise guesses from the inverse bind matrices)."""
    clear_scene()
    scene = bpy.context.scene
    scene.render.fps = int(round(fps))
    scene.render.fps_base = 1.0
    # SMOOTH: Blender 3.4's flat/auto shading path calls np.bool, gone from NumPy >= 1.24.
    bpy.ops.import_scene.gltf(
        filepath=path, import_shading="SMOOTH", guess_original_bind_pose=not node_rest
    )
    arms = [o for o in bpy.data.objects if o.type == "ARMATURE"]
    if len(arms) != 1:
        fail("%s: expected one armature, found %d" % (path, len(arms)))
    return arms[0]


def foot_bones(arm, roots):
    """Each foot's bones: the named ones and everything under them (toes)."""
    names = set()
    for root in roots:
        bone = arm.data.bones.get(root)
        if bone is None:
            fail("no bone %s (bones: %s)" % (root, ", ".join(b.name for b in arm.data.bones)))
        names.add(bone.name)
        names.update(c.name for c in bone.children_recursive)
    return names


def foot_vertices(arm, feet):
    """Per mesh object, the vertex indices of each foot: vertices whose strongest group
    is a foot bone, or every vertex of a mesh parented to one."""
    sides = [foot_bones(arm, feet["left"]), foot_bones(arm, feet["right"])]
    out = []
    for obj in bpy.data.objects:
        if obj.type != "MESH":
            continue
        picked = [[], []]
        if obj.parent_type == "BONE" and obj.parent_bone:
            for s, bones in enumerate(sides):
                if obj.parent_bone in bones:
                    picked[s] = list(range(len(obj.data.vertices)))
        else:
            groups = {g.index: g.name for g in obj.vertex_groups}
            for v in obj.data.vertices:
                if not v.groups:
                    continue
                best = max(v.groups, key=lambda g: g.weight)
                name = groups.get(best.group)
                for s, bones in enumerate(sides):
                    if name in bones:
                        picked[s].append(v.index)
        if picked[0] or picked[1]:
            out.append((obj, [np.array(p, dtype=np.int64) for p in picked]))
    if not any(len(p[0]) for _, p in out) or not any(len(p[1]) for _, p in out):
        fail("no vertices move with the feet %s" % feet)
    return out


def lowest_per_foot(feet_verts):
    """The lowest world Z of each foot's vertices on the current frame, deformed."""
    depsgraph = bpy.context.evaluated_depsgraph_get()
    low = [float("inf"), float("inf")]
    for obj, picked in feet_verts:
        ev = obj.evaluated_get(depsgraph)
        mesh = ev.to_mesh()
        co = np.empty(len(mesh.vertices) * 3, dtype=np.float64)
        mesh.vertices.foreach_get("co", co)
        co = co.reshape(-1, 3)
        m = np.array(ev.matrix_world)
        z = co @ m[2, :3] + m[2, 3]
        for s in range(2):
            if len(picked[s]):
                low[s] = min(low[s], float(z[picked[s]].min()))
        ev.to_mesh_clear()
    return low


def set_action(arm, name):
    """The armature's action from the clip `name` (Blender 3.4's importer names it
    `name_ArmatureObject`; the feet are bones or parented to bones, so that is enough)."""
    for cand in (name + "_" + arm.name, name):
        act = bpy.data.actions.get(cand)
        if act is not None:
            if arm.animation_data is None:
                arm.animation_data_create()
            arm.animation_data.action = act
            return act
    fail("no action %s (actions: %s)" % (name, ", ".join(a.name for a in bpy.data.actions)))


def measure(rig, fps):
    floor_spec = rig["floor"]
    name = floor_spec.get("action")
    arm = import_glb(floor_spec["path"], fps, node_rest=not name)
    feet = foot_vertices(arm, rig["feet"])
    scene = bpy.context.scene
    if name:
        action = set_action(arm, name)
        start, end = action.frame_range
        n = max(1, int(floor_spec.get("frames", 12)))
        samples = sorted({int(round(start + (end - start) * k / max(1, n - 1))) for k in range(n)})
        heights = []
        for f in samples:
            scene.frame_set(f)
            heights.append(min(lowest_per_foot(feet)))
    else:
        # The file's own node transforms, nothing animated: every pose bone at its rest.
        if arm.animation_data:
            arm.animation_data.action = None
        for pb in arm.pose.bones:
            pb.matrix_basis.identity()
        scene.frame_set(0)
        heights = [min(lowest_per_foot(feet))]
    floor = min(heights)

    take = rig["take"]
    arm = import_glb(take["path"], fps)
    feet = foot_vertices(arm, rig["feet"])
    lowest = []
    for f in take["frames"]:
        # Keys sit at time x fps: frame k of the take is Blender frame k.
        scene.frame_set(int(f))
        lowest.append(lowest_per_foot(feet))
    report = {
        "name": rig["name"],
        "blender": bpy.app.version_string,
        "floor_m": floor,
        "floor_range_m": [min(heights), max(heights)],
        "frames": take["frames"],
        "lowest_m": lowest,
        "vertices": [int(sum(len(p[s]) for _, p in feet)) for s in range(2)],
    }
    print("BLENDER_FLOOR " + json.dumps(report))
    return report


def main():
    argv = sys.argv[sys.argv.index("--") + 1 :] if "--" in sys.argv else []
    if len(argv) != 2:
        fail("usage: blender -b --python blender_floor_check.py -- SPEC.json OUT.json")
    with open(argv[0]) as f:
        spec = json.load(f)
    reports = [measure(rig, spec.get("fps", 30)) for rig in spec["rigs"]]
    tmp = argv[1] + ".tmp"
    with open(tmp, "w") as f:
        json.dump({"rigs": reports}, f)
    import os

    os.replace(tmp, argv[1])


main()
