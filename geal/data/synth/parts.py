"""Named parts made of trimesh primitives, assembled into one object and sampled on its surface.

Shapes are built y-up (like PIAD and LASO): the object stands on the plane y = 0 unless it is a
flat thing lying on it. Every primitive is created by ``trimesh.creation`` in its own frame and then
placed; some are split by face orientation into sub-parts (the inside and outside of a tube, the top
of a box), so that e.g. "interior" and "body" of a mug are different parts.
"""
import functools

import numpy as np
import trimesh

# trimesh builds cylinders, annuli and capsules along z; geal's objects are y-up.
_Z_TO_Y = trimesh.transformations.rotation_matrix(-np.pi / 2, [1, 0, 0])
_Z_TO_X = trimesh.transformations.rotation_matrix(np.pi / 2, [0, 1, 0])
_AXES = {"y": _Z_TO_Y, "x": _Z_TO_X, "z": np.eye(4)}
# Boxes are the commonest part (keys, legs): build the unit box once and scale it (a fresh
# trimesh.creation.box costs ~1 ms, mostly validation we do not need).
_UNIT_BOX = (np.asarray(trimesh.creation.box(extents=(1.0, 1.0, 1.0)).vertices, dtype=np.float64),
             np.asarray(trimesh.creation.box(extents=(1.0, 1.0, 1.0)).faces, dtype=np.int64))


@functools.lru_cache(maxsize=None)
def _unit_cylinder(sections: int) -> tuple:
    """Radius-1, height-1 cylinder along z, built once per section count and then scaled
    (trimesh.creation.cylinder re-validates the mesh on every call, several ms each)."""
    mesh = trimesh.creation.cylinder(radius=1.0, height=1.0, sections=sections)
    return np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int64)


def _transformed_arrays(vertices, faces, matrix) -> tuple:
    return (np.asarray(trimesh.transformations.transform_points(vertices, matrix), dtype=np.float64),
            np.asarray(faces, dtype=np.int64))


def _transformed(mesh: trimesh.Trimesh, matrix) -> tuple:
    vertices = trimesh.transformations.transform_points(mesh.vertices, matrix)
    return np.asarray(vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int64)


def face_categories(vertices, faces, axis=(0.0, 1.0, 0.0)) -> np.ndarray:
    """Classify faces of a primitive centred on an axis through the origin.

    Returns:
        int array [F]: 0 top (normal along +axis), 1 bottom (-axis), 2 outer (normal away from the
        axis), 3 inner (normal towards the axis, e.g. the inside wall of a tube).
    """
    axis = np.asarray(axis, dtype=np.float64)
    triangles = vertices[faces]
    normals = np.cross(triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0])
    normals /= np.linalg.norm(normals, axis=1, keepdims=True) + 1e-12
    centres = triangles.mean(axis=1)
    radial = centres - np.outer(centres @ axis, axis)
    along = normals @ axis
    outward = np.einsum("ij,ij->i", normals, radial)
    categories = np.where(outward >= 0.0, 2, 3)
    categories[along > 0.7] = 0
    categories[along < -0.7] = 1
    return categories


class PartBuilder:
    """Collects named triangle sets; one object = one builder."""

    def __init__(self):
        self.vertices, self.faces, self.face_names = [], [], []

    def _add(self, name: str, vertices, faces, offset=(0, 0, 0), rotation=None):
        vertices = np.asarray(vertices, dtype=np.float64)
        if rotation is not None:
            vertices = vertices @ np.asarray(rotation, dtype=np.float64).T
        vertices = vertices + np.asarray(offset, dtype=np.float64)
        self.vertices.append(vertices)
        self.faces.append(np.asarray(faces, dtype=np.int64))
        self.face_names.append(np.full(len(faces), name, dtype=object))

    def _add_split(self, names: dict, vertices, faces, offset, rotation=None, axis=(0.0, 1.0, 0.0)):
        """Add one primitive as several parts chosen by face orientation (see face_categories).

        Args:
            names: dict with keys among top/bottom/outer/inner -> part name ("default" for the rest).
        """
        categories = face_categories(vertices, faces, axis)
        for code, key in enumerate(("top", "bottom", "outer", "inner")):
            selected = faces[categories == code]
            if len(selected):
                self._add(names.get(key, names["default"]), vertices, selected, offset, rotation)

    # --- primitives ------------------------------------------------------------------------------
    def box(self, name, size, centre, rotation=None, split=None):
        """An axis-aligned box of ``size`` (x, y, z) at ``centre`` (optionally rotated about it)."""
        vertices, faces = _UNIT_BOX[0] * np.asarray(size, dtype=np.float64), _UNIT_BOX[1]
        if split:
            self._add_split({"default": name, **split}, vertices, faces, centre, rotation)
        else:
            self._add(name, vertices, faces, centre, rotation)

    def cylinder(self, name, radius, height, centre, axis="y", split=None, sections=24, rotation=None):
        """A closed cylinder; ``split`` maps top/bottom/outer to part names (for the y axis)."""
        unit_vertices, faces = _unit_cylinder(sections)
        vertices, faces = _transformed_arrays(unit_vertices * [radius, radius, height], faces, _AXES[axis])
        if split:
            self._add_split({"default": name, **split}, vertices, faces, centre, rotation,
                            axis=_AXES[axis][:3, 2])
        else:
            self._add(name, vertices, faces, centre, rotation)

    def tube(self, names: dict, r_outer, r_inner, height, centre, axis="y", sections=28):
        """An open tube (annulus); ``names`` maps outer/inner/top/bottom (+ default) to part names."""
        mesh = trimesh.creation.annulus(r_min=r_inner, r_max=r_outer, height=height, sections=sections)
        vertices, faces = _transformed(mesh, _AXES[axis])
        self._add_split(names, vertices, faces, centre, axis=_AXES[axis][:3, 2])

    def sphere(self, name, radius, centre, scale=(1.0, 1.0, 1.0), subdivisions=2):
        mesh = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
        self._add(name, np.asarray(mesh.vertices) * np.asarray(scale), mesh.faces, centre)

    def capsule(self, name, radius, length, centre, axis="y"):
        mesh = trimesh.creation.capsule(height=length, radius=radius, count=[12, 12])
        vertices, faces = _transformed(mesh, _AXES[axis])
        self._add(name, vertices, faces, centre)

    def torus_arc(self, name, major, minor, centre, keep, rotation=None, upper_name=None, upper_from=None):
        """Part of a torus (a handle, a headband): faces whose centre satisfies ``keep``.

        Args:
            major, minor: torus radii; the ring lies in the xy plane before ``rotation``.
            keep: function of face centres [F, 3] (torus frame) -> bool [F].
            rotation: optional 3x3 rotation applied about the torus centre.
            upper_name, upper_from: optional second part for faces with centre y >= upper_from
                (e.g. the top of a bag handle, where one lifts it).
        """
        mesh = trimesh.creation.torus(major_radius=major, minor_radius=minor, major_sections=32,
                                      minor_sections=10)
        vertices, faces = np.asarray(mesh.vertices), np.asarray(mesh.faces)
        centres = vertices[faces].mean(axis=1)
        chosen = keep(centres)
        if upper_name is not None:
            upper = chosen & (centres[:, 1] >= upper_from)
            self._add(upper_name, vertices, faces[upper], centre, rotation)
            chosen = chosen & ~upper
        self._add(name, vertices, faces[chosen], centre, rotation)

    # --- assembly --------------------------------------------------------------------------------
    def assemble(self):
        """Returns (mesh, part_names, face_part [F] index into part_names)."""
        if not self.vertices:
            raise ValueError("an object needs at least one part")
        offsets = np.cumsum([0] + [len(v) for v in self.vertices[:-1]])
        vertices = np.concatenate(self.vertices)
        faces = np.concatenate([f + o for f, o in zip(self.faces, offsets)])
        names = np.concatenate(self.face_names)
        part_names = sorted(set(names.tolist()))
        lookup = {name: index for index, name in enumerate(part_names)}
        face_part = np.array([lookup[name] for name in names], dtype=np.int64)
        mesh = trimesh.Trimesh(vertices=vertices, faces=faces, process=False)
        return mesh, part_names, face_part


def sample_parts(builder: PartBuilder, count: int, rng: np.random.Generator):
    """Sample ``count`` surface points, parts proportionally to their area.

    Returns:
        (points float32 [count, 3], normals float32 [count, 3] (outward face normals),
        part_names list, point_part int [count] index into part_names)
    """
    mesh, part_names, face_part = builder.assemble()
    points, face_index = trimesh.sample.sample_surface(mesh, count, seed=rng)
    normals = mesh.face_normals[face_index]
    return (np.asarray(points, dtype=np.float32), np.asarray(normals, dtype=np.float32),
            part_names, face_part[face_index])
