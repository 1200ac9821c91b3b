"""Drop your own objects into the bin and save the rendered scene.

    .venv/bin/python examples/scene_from_your_objects.py PATH_TO_OBJECTS --objects 6 --out out/my_scene

PATH_TO_OBJECTS holds OBJ/STL/PLY meshes, URDF/SDF files, or a YCB-style
`<name>/google_16k/textured.obj` layout. Without it, the default library is used.
"""

import argparse
from pathlib import Path

from s4g_drake.world.capture import capture_scene
from s4g_drake.world.config import load_workcell_config
from s4g_drake.world.objects import default_library, load_object_folder

parser = argparse.ArgumentParser()
parser.add_argument("objects_folder", type=Path, nargs="?")
parser.add_argument("--objects", type=int, default=6)
parser.add_argument("--seed", type=int, default=0)
parser.add_argument("--out", type=Path, default=Path("out/my_scene"))
args = parser.parse_args()

library = default_library() if args.objects_folder is None else load_object_folder(args.objects_folder)
record = capture_scene(library, args.objects, args.seed, load_workcell_config())
record.save(args.out)
print(record.summary())
for name, pose in zip(record.object_names, record.object_poses):
    print(f"  {name:30s} at {pose[:3, 3].round(3)}")
