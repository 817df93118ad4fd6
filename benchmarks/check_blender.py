"""What Blender's glTF importer makes of a rigjax ``rig.glb`` (or an animated ``walk.glb``).

Run with a Python that has Blender's ``bpy`` module (not a rigjax dependency; about 300 MB)::

    python3.11 -m venv /work/bpyenv && /work/bpyenv/bin/pip install bpy==4.2.0
    /work/bpyenv/bin/python benchmarks/check_blender.py RIG_DIR/rig.glb [walk.glb ...]

For each file it prints the armature's bones (and whether every ``.L`` bone's head has x > 0
and every ``.R`` one x < 0 in Blender's frame, where glTF +x stays +x: the character's left when
it faces +z in its file), each mesh's vertex groups, UV layers and materials (with their image
texture nodes: image names and sizes) and the imported animation actions. Exit status 1 if a
file imports no armature.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import bpy  # Blender as a Python module: only in a separate environment (see above)


def report(path: Path) -> bool:
    bpy.ops.wm.read_factory_settings(use_empty=True)
    for action in list(bpy.data.actions):
        bpy.data.actions.remove(action)
    bpy.ops.import_scene.gltf(filepath=str(path))
    print(f"== {path}")
    arms = [o for o in bpy.context.scene.objects if o.type == "ARMATURE"]
    shapes = {pb.custom_shape for a in arms for pb in a.pose.bones if pb.custom_shape is not None}
    meshes = [o for o in bpy.context.scene.objects if o.type == "MESH" and o not in shapes]
    for arm in arms:
        bones = arm.data.bones
        heads = {b.name: (arm.matrix_world @ b.head_local) for b in bones}
        left = [n for n in heads if n.endswith(".L")]
        right = [n for n in heads if n.endswith(".R")]
        print(f"armature {arm.name!r}: {len(bones)} bones: {', '.join(b.name for b in bones)}")
        print(f"  .L bones with head x > 0: {sum(heads[n].x > 0 for n in left)}/{len(left)}; "
              f".R bones with head x < 0: {sum(heads[n].x < 0 for n in right)}/{len(right)}")
        for n in sorted(left)[:3]:
            print(f"  {n}: head ({heads[n].x:.3f}, {heads[n].y:.3f}, {heads[n].z:.3f})")
        if shapes:
            print(f"  bone display shapes (made by the importer): {sorted(o.name for o in shapes)}")
    for obj in meshes:
        me = obj.data
        mods = [m.type for m in obj.modifiers]
        print(f"mesh {obj.name!r}: {len(me.vertices)} vertices, {len(me.polygons)} faces, "
              f"{len(obj.vertex_groups)} vertex groups, modifiers {mods}, parent "
              f"{obj.parent.name if obj.parent else None!r}")
        print(f"  UV layers: {[uv.name for uv in me.uv_layers]}")
        for mat in me.materials:
            if mat is None:
                print("  material: None")
                continue
            images = []
            if mat.use_nodes:
                for node in mat.node_tree.nodes:
                    if node.type == "TEX_IMAGE" and node.image is not None:
                        im = node.image
                        linked = [lk.to_socket.name for out in node.outputs for lk in out.links]
                        images.append(f"{im.name} {im.size[0]}x{im.size[1]} -> {linked}")
            print(f"  material {mat.name!r}: image textures {images or 'none'}")
    actions = list(bpy.data.actions)
    print(f"actions: {len(actions)}" + "".join(
        f"\n  {a.name!r}: frames {a.frame_range[0]:.0f}..{a.frame_range[1]:.0f}, {len(a.fcurves)} fcurves"
        for a in actions
    ))
    return bool(arms)


def main(argv: list[str]) -> int:
    if not argv:
        print(__doc__)
        return 2
    ok = [report(Path(p)) for p in argv]
    return 0 if all(ok) else 1


if __name__ == "__main__":
    code = main(sys.argv[1:])
    sys.stdout.flush()
    os._exit(code)  # bpy 4.2 as a module segfaults in the interpreter's shutdown after a glTF import
