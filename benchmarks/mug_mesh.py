"""Write a y-up mug mesh that is not geal-synth's: a closed cylinder body (radius 4 cm, height 10 cm)
and a torus handle (major radius 3 cm, tube radius 7 mm) on its +x side, built with trimesh. A
check of `geal predict` on a mesh the model never saw:

    python benchmarks/mug_mesh.py /tmp/mug.obj
    geal predict --checkpoint RUN/stage2/best.pt --points /tmp/mug.obj --question "Where would you grasp this mug?"
"""
from __future__ import annotations

import argparse
import math
import os
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))

from geal.pointcloud_io import MESH_SUFFIXES  # noqa: E402

# the mesh files `geal predict` reads, but .gltf, which trimesh writes as several files
FORMATS = tuple(s for s in (".ply",) + MESH_SUFFIXES if s != ".gltf")


def mug_mesh():
    """trimesh.Trimesh of the mug, y up, in metres."""
    import trimesh

    body = trimesh.creation.cylinder(radius=0.04, height=0.10, sections=64)  # axis z
    handle = trimesh.creation.torus(major_radius=0.03, minor_radius=0.007, major_sections=64, minor_sections=24)
    handle.apply_transform(trimesh.transformations.rotation_matrix(math.pi / 2, [1, 0, 0]))  # ring in the x-z plane
    handle.apply_translation([0.045, 0.0, 0.0])
    mug = trimesh.util.concatenate([body, handle])
    mug.apply_transform(trimesh.transformations.rotation_matrix(-math.pi / 2, [1, 0, 0]))  # z up -> y up
    return mug


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("path", help="output mesh (" + ", ".join(FORMATS) + ")")
    args = ap.parse_args(argv)
    from geal.atomic import atomic_save
    kind = os.path.splitext(args.path)[1].lower()
    if kind not in FORMATS:
        raise ValueError(f"path: expected a mesh file name ending in one of {', '.join(FORMATS)}, got {args.path!r}")
    atomic_save(args.path, lambda name: mug_mesh().export(name, file_type=kind[1:]))  # no half-written mesh
    print(f"wrote {args.path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
