"""Benchmark scenes built the way GEAL builds them (SPEC §3), without importing geal.

Objects are trimesh primitives (and two composites, a mug and a table) whose surfaces are sampled,
normalised to radius 0.5, and turned into one isotropic Gaussian per point: σ = (mean squared
distance to the 3 nearest neighbours)^0.55, identity rotation, opacity 0.8. Cameras are GEAL's rig:
radius 1.6 around the origin, 8 azimuths at elevation 0 and 4 elevations at azimuth 0, vertical fov
49.1°, y-up world, OpenCV camera axes. geal_splat must not import geal, so this is a small,
independent restatement of the same rules for benchmarking only.
"""
from __future__ import annotations

import math

import numpy as np
import torch
import trimesh
from scipy.spatial import cKDTree

AZIMUTHS = (-180, -135, -90, -45, 0, 45, 90, 135)  # degrees, at elevation 0
ELEVATIONS = (-89, -45, 45, 89)  # degrees, at azimuth 0
CAMERA_RADIUS = 1.6
FOV_Y_DEG = 49.1
OPACITY = 0.8


def _mug():
    body = trimesh.creation.cylinder(radius=0.4, height=1.0)
    handle = trimesh.creation.torus(major_radius=0.3, minor_radius=0.07)
    handle.apply_transform(trimesh.transformations.rotation_matrix(math.pi / 2, [1, 0, 0]))
    handle.apply_translation([0.45, 0, 0])
    return trimesh.util.concatenate([body, handle])


def _table():
    top = trimesh.creation.box(extents=[1.2, 0.08, 0.8])
    top.apply_translation([0, 0.5, 0])
    legs = []
    for sx in (-0.5, 0.5):
        for sz in (-0.3, 0.3):
            leg = trimesh.creation.cylinder(radius=0.04, height=1.0)
            leg.apply_transform(trimesh.transformations.rotation_matrix(math.pi / 2, [1, 0, 0]))
            leg.apply_translation([sx, 0.0, sz])
            legs.append(leg)
    return trimesh.util.concatenate([top] + legs)


def object_meshes() -> list:
    """Eight small 'objects': six primitives and two composites."""
    return [
        trimesh.creation.box(extents=[1.0, 0.6, 0.4]),
        trimesh.creation.icosphere(subdivisions=3),
        trimesh.creation.cylinder(radius=0.3, height=1.2),
        trimesh.creation.capsule(radius=0.25, height=0.8),
        trimesh.creation.cone(radius=0.5, height=1.0),
        trimesh.creation.torus(major_radius=0.5, minor_radius=0.15),
        _mug(),
        _table(),
    ]


def sample_cloud(mesh, n_points: int, seed: int) -> np.ndarray:
    """Surface samples, centroid subtracted, divided by the largest norm, times 0.5. -> [n, 3]"""
    points, _ = trimesh.sample.sample_surface(mesh, n_points, seed=seed)
    points = points - points.mean(axis=0)
    return 0.5 * points / np.linalg.norm(points, axis=1).max()


def cloud_to_gaussians(points: np.ndarray) -> dict:
    """SPEC §3: one isotropic Gaussian per point. points [N, 3] -> means, quats, scales, opacities."""
    dist, _ = cKDTree(points).query(points, k=4)  # the first neighbour is the point itself
    sigma = np.mean(dist[:, 1:] ** 2, axis=1) ** 0.55
    n = len(points)
    quats = np.zeros((n, 4))
    quats[:, 0] = 1.0
    return dict(
        means=torch.tensor(points, dtype=torch.float32),
        quats=torch.tensor(quats, dtype=torch.float32),
        scales=torch.tensor(np.repeat(sigma[:, None], 3, axis=1), dtype=torch.float32),
        opacities=torch.full((n,), OPACITY, dtype=torch.float32),
    )


def look_at(eye: np.ndarray, up=(0.0, 1.0, 0.0)) -> np.ndarray:
    """World-to-camera matrix (OpenCV: x right, y down, z forward) looking at the origin. -> [4, 4]"""
    z = -eye / np.linalg.norm(eye)
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-6:  # looking straight along the up axis
        x = np.cross(z, (0.0, 0.0, 1.0))
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    view = np.eye(4)
    view[:3, :3] = np.stack([x, y, z])
    view[:3, 3] = -view[:3, :3] @ eye
    return view


def camera_rig(n_views: int = 12, width: int = 112, height: int = 112):
    """GEAL's 12 cameras (or the first n_views). Returns viewmats [V, 4, 4], Ks [V, 3, 3] float32."""
    dirs = [(0, a) for a in AZIMUTHS] + [(e, 0) for e in ELEVATIONS]
    views = []
    for elev, azim in dirs[:n_views]:
        e, a = math.radians(elev), math.radians(azim)
        eye = CAMERA_RADIUS * np.array([math.cos(e) * math.sin(a), math.sin(e), math.cos(e) * math.cos(a)])
        views.append(look_at(eye))
    focal = 0.5 * height / math.tan(math.radians(FOV_Y_DEG) / 2)  # 122.6 px at 112 px
    K = np.array([[focal, 0, width / 2], [0, focal, height / 2], [0, 0, 1.0]])
    return (torch.tensor(np.stack(views), dtype=torch.float32),
            torch.tensor(np.stack([K] * len(views)), dtype=torch.float32))


def geal_batch(n_objects: int = 8, n_points: int = 2048, n_views: int = 12, width: int = 112,
               height: int = 112, channels: int = 64, seed: int = 0, first_object: int = 0) -> dict:
    """A batch of B objects x V views: Gaussians [B, N, ...], cameras [B, V, ...], features [B, N, D].

    Objects cycle through :func:`object_meshes` starting at ``first_object`` (6 is the mug).
    Features are random (GEAL splats learned point features; their values do not change the work).
    """
    meshes = object_meshes()
    gaussians = [cloud_to_gaussians(sample_cloud(meshes[(first_object + i) % len(meshes)], n_points, seed + i))
                 for i in range(n_objects)]
    scene = {k: torch.stack([g[k] for g in gaussians]) for k in gaussians[0]}
    viewmats, Ks = camera_rig(n_views, width, height)
    scene["viewmats"] = viewmats.expand(n_objects, -1, -1, -1).contiguous()
    scene["Ks"] = Ks.expand(n_objects, -1, -1, -1).contiguous()
    gen = torch.Generator().manual_seed(seed)
    scene["colors"] = torch.rand(n_objects, n_points, channels, generator=gen)
    scene["width"], scene["height"] = width, height
    return scene
