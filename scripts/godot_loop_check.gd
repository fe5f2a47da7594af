# Run by tests/export.rs (`godot3 --no-window --path PROJECT -s godot_loop_check.gd`)
# after Godot 3 has imported PROJECT/take.glb: prints one line
# `GODOT_LOOP {json}` with each animation's name, loop flag, length, and the largest
# rotation gap (radians) between its first and last keys, per track path.
extends SceneTree

func find_player(n):
	if n is AnimationPlayer:
		return n
	for c in n.get_children():
		var p = find_player(c)
		if p != null:
			return p
	return null

func _init():
	var scene = load("res://take.glb")
	if scene == null:
		print("GODOT_LOOP {\"error\": \"take.glb was not imported\"}")
		quit(1)
		return
	var ap = find_player(scene.instance())
	if ap == null:
		print("GODOT_LOOP {\"error\": \"no AnimationPlayer in take.glb\"}")
		quit(1)
		return
	var out = {"animations": []}
	for name in ap.get_animation_list():
		var a = ap.get_animation(name)
		var gaps = {}
		for t in range(a.get_track_count()):
			var n = a.track_get_key_count(t)
			if n < 2:
				continue
			var first = a.track_get_key_value(t, 0)
			var last = a.track_get_key_value(t, n - 1)
			if typeof(first) == TYPE_DICTIONARY and first.has("rotation"):
				var d = abs(first["rotation"].dot(last["rotation"]))
				gaps[str(a.track_get_path(t))] = 2.0 * acos(min(d, 1.0))
		out["animations"].append({"name": name, "loop": a.loop, "length": a.length, "tracks": a.get_track_count(), "rotation_gaps": gaps})
	print("GODOT_LOOP " + to_json(out))
	quit(0)
