"""Ray casting of the room (open3d's RaycastingScene): colour and z-depth with the internal pinhole model.

The ray of pixel (u, v) has the OpenGL camera direction ((u - cx)/fx, -(v - cy)/fy, -1) (see
engine.data.sequence); it is not normalised, so the ray parameter of the hit is the z-depth itself.
Colour is the texture at the hit point times Lambertian shading under one fixed directional light plus
ambient light: it depends on the surface point only, never on the viewpoint.
"""

from __future__ import annotations

import numpy as np
import open3d as o3d

from engine.data.sequence import Intrinsics
from engine.data.synthetic.scene import Room
from engine.data.synthetic.texture import ProceduralTexture

LIGHT_DIRECTION = np.array([0.3, 0.5, 1.0]) / np.linalg.norm([0.3, 0.5, 1.0])  # towards the light, builder frame
AMBIENT = 0.4
# open3d tensors get an explicit dtype (the array's own) and device: open3d's stubs mark both required,
# though at runtime they default to exactly these
_CPU = o3d.core.Device("CPU:0")


class Renderer:
    """Renders views of one textured room (builder frame)."""

    def __init__(self, room: Room, texture: ProceduralTexture):
        vertices, faces, self._face_material = room.triangles()
        self._scene = o3d.t.geometry.RaycastingScene()
        self._scene.add_triangles(
            o3d.core.Tensor(vertices.astype(np.float32), o3d.core.float32, _CPU),
            o3d.core.Tensor(faces.astype(np.uint32), o3d.core.uint32, _CPU),
        )
        self._texture = texture
        self._directions_for: Intrinsics | None = None
        self._directions = np.zeros((0, 3), dtype=np.float32)

    def render(self, c2w: np.ndarray, intrinsics: Intrinsics) -> tuple[np.ndarray, np.ndarray]:
        """Colour [H, W, 3] float32 in [0, 1] and z-depth [H, W] float32 metres (0 where a ray hits nothing)
        of the camera `c2w` (OpenGL camera-to-world [4, 4], builder frame)."""
        camera_directions = self._camera_directions(intrinsics)
        rays = np.empty((len(camera_directions), 6), dtype=np.float32)
        rays[:, :3] = c2w[:3, 3]
        rays[:, 3:] = camera_directions @ np.ascontiguousarray(c2w[:3, :3].T, dtype=np.float32)  # C order: BLAS
        hits = self._scene.cast_rays(o3d.core.Tensor(rays, o3d.core.float32, _CPU))
        t_hit = hits["t_hit"].numpy()
        hit = np.isfinite(t_hit)
        depth = np.where(hit, t_hit, 0.0)
        points = rays[:, :3] + depth[:, None] * rays[:, 3:]
        materials = self._face_material[np.where(hit, hits["primitive_ids"].numpy(), 0)]
        lambert = np.clip(hits["primitive_normals"].numpy() @ LIGHT_DIRECTION.astype(np.float32), 0.0, None)
        shade = np.where(hit, AMBIENT + (1.0 - AMBIENT) * lambert, 0.0)
        rgb = self._texture.albedo(points, materials) * shade[:, None]
        shape = (intrinsics.height, intrinsics.width)
        return rgb.reshape(*shape, 3), depth.reshape(shape)

    def _camera_directions(self, intrinsics: Intrinsics) -> np.ndarray:
        if self._directions_for != intrinsics:  # one camera per sequence: compute its rays once
            self._directions = intrinsics.camera_directions().reshape(-1, 3)
            self._directions_for = intrinsics
        return self._directions

    def distance(self, points: np.ndarray) -> np.ndarray:
        """Unsigned distance [N] from points [N, 3] (builder frame) to the nearest surface of the room."""
        query = o3d.core.Tensor(np.asarray(points, dtype=np.float32), o3d.core.float32, _CPU)
        return self._scene.compute_distance(query).numpy()
