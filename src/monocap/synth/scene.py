"""Synthetic rooms: a textured floor and walls, posters (real photographs), box furniture and occluders.

World frame: +Y up, ground plane y = 0, metres. The person moves inside ``region`` (x and z bounds); furniture
is placed outside it, occluders between the camera and the region.
Textures are scikit-image's bundled photographs (brick, gravel, grass, coffee, chelsea, rocket, astronaut).
"""

from dataclasses import dataclass

import numpy as np

from monocap.synth.render import Mesh, concat_meshes


@dataclass(frozen=True)
class Scene:
    """The static part of a sequence: its mesh, textures and light (``light``: (3,) direction toward it).

    occluders: names of the occluding objects placed (e.g. ``("table",)``) — they hide part of the person.
    """

    mesh: Mesh
    textures: list[np.ndarray]
    light: np.ndarray
    occluders: tuple[str, ...]


def quad(
    origin: np.ndarray,
    u_axis: np.ndarray,
    v_axis: np.ndarray,
    color: tuple[float, float, float],
    texture: int = -1,
    texture_size: tuple[float, float] = (1.0, 1.0),
    cell: float = 0.5,
) -> Mesh:
    """A planar rectangle ``origin + a u_axis + b v_axis`` (a, b in [0, 1]), split into cells of at most
    ``cell`` metres; UVs repeat every ``texture_size`` metres. Normal = u x v."""
    origin, u_axis, v_axis = (np.asarray(a, dtype=np.float64) for a in (origin, u_axis, v_axis))
    lu, lv = np.linalg.norm(u_axis), np.linalg.norm(v_axis)
    nu, nv = max(1, int(np.ceil(lu / cell))), max(1, int(np.ceil(lv / cell)))
    a, b = np.meshgrid(np.linspace(0, 1, nu + 1), np.linspace(0, 1, nv + 1), indexing="ij")
    verts = origin + a.reshape(-1, 1) * u_axis + b.reshape(-1, 1) * v_axis
    idx = np.arange((nu + 1) * (nv + 1)).reshape(nu + 1, nv + 1)
    p, q, r, s = idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]
    faces = np.concatenate([np.stack([p, q, r], -1).reshape(-1, 3), np.stack([p, r, s], -1).reshape(-1, 3)])
    normal = np.cross(u_axis, v_axis)
    normal /= np.linalg.norm(normal)
    uv = np.stack([a.reshape(-1) * lu / texture_size[0], b.reshape(-1) * lv / texture_size[1]], -1)
    n = len(verts)
    return Mesh(
        vertices=verts,
        faces=faces.astype(np.int64),
        colors=np.tile(np.asarray(color, dtype=np.float64), (n, 1)),
        normals=np.tile(normal, (n, 1)),
        uv=uv,
        face_texture=np.full(len(faces), texture, dtype=np.int64),
        face_label=np.zeros(len(faces), dtype=np.int8),
    )


def box(
    centre: np.ndarray, size: np.ndarray, color: tuple[float, float, float], texture: int = -1, yaw: float = 0.0
) -> Mesh:
    """An axis-aligned (then yawed about +Y) box standing on ``centre`` (its bottom face's centre)."""
    sx, sy, sz = size
    c, s = np.cos(yaw), np.sin(yaw)
    rot = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    ex, ey, ez = rot @ [sx, 0, 0], np.array([0, sy, 0.0]), rot @ [0, 0, sz]
    base = np.asarray(centre, dtype=np.float64) - ex / 2 - ez / 2
    faces = [
        quad(base, ex, ey, color, texture),  # front (-z side)
        quad(base + ez + ex, -ex, ey, color, texture),  # back
        quad(base + ez, -ez, ey, color, texture),  # left
        quad(base + ex, ez, ey, color, texture),  # right
        quad(base + ey, ez, ex, color, texture),  # top
    ]
    return concat_meshes(faces)


def load_textures() -> list[np.ndarray]:
    """The texture list used by rooms, as float RGB in [0, 1]; gray photographs are replicated to RGB."""
    from skimage import data

    out = []
    for name in TEXTURE_NAMES:
        img = getattr(data, name)().astype(np.float64) / 255.0
        if img.ndim == 2:
            img = np.repeat(img[..., None], 3, axis=2)
        out.append(img[..., :3])
    return out


TEXTURE_NAMES = ("brick", "gravel", "grass", "coffee", "chelsea", "rocket", "astronaut", "camera")
TEX = {name: i for i, name in enumerate(TEXTURE_NAMES)}
POSTERS = ("coffee", "chelsea", "rocket", "astronaut", "camera")


def _tint(rng: np.random.Generator, base: tuple[float, float, float], spread: float = 0.15) -> tuple:
    return tuple(np.clip(np.asarray(base) + rng.uniform(-spread, spread, 3), 0.05, 1.0))


def _in_view_corridor(point: np.ndarray, camera: np.ndarray, targets: np.ndarray, margin: float = 1.4) -> bool:
    """Whether a floor point (x, z) lies within ``margin`` of a sight line from the camera to a target."""
    cam = camera[[0, 2]]
    for target in targets:
        d = target - cam
        s = np.clip((point - cam) @ d / max(d @ d, 1e-9), 0, 1)
        if np.linalg.norm(cam + s * d - point) < margin:
            return True
    return False


def make_room(
    rng: np.random.Generator,
    region: tuple[float, float, float, float],
    camera_position: np.ndarray,
    occluder: str | None = None,
    person_path: np.ndarray | None = None,
    camera_path: np.ndarray | None = None,
) -> Scene:
    """A room around ``region`` = (xmin, xmax, zmin, zmax) seen from ``camera_position``.

    occluder: None, ``"table"`` (a table between camera and person, hiding the legs) or ``"pillar"`` (a pillar
    the person passes behind). ``person_path`` (T, 3) places the occluder on the camera-to-path line.
    The square room is at least 10 m wide and contains the region and every camera position (``camera_path``,
    (T, 3)) with 1.5 m to spare, so no camera ever looks at a wall from outside.
    """
    xmin, xmax, zmin, zmax = region
    cams = camera_path if camera_path is not None else camera_position[None]
    lo = np.minimum([xmin, zmin], cams[:, [0, 2]].min(axis=0))
    hi = np.maximum([xmax, zmax], cams[:, [0, 2]].max(axis=0))
    half = max(5.0, float((hi - lo).max()) / 2 + 1.5)
    size = 2 * half
    floor_tex = rng.choice([TEX["gravel"], TEX["grass"], TEX["brick"]])
    floor_color = _tint(rng, rng.choice([(0.75, 0.6, 0.45), (0.6, 0.6, 0.62), (0.55, 0.65, 0.5)]))
    cx, cz = (lo + hi) / 2
    parts = [
        quad([cx - half, 0, cz - half], [0, 0, size], [size, 0, 0], floor_color, floor_tex, (1.5, 1.5)),
    ]
    wall_h = 3.0
    wall_color = _tint(rng, rng.choice([(0.85, 0.8, 0.7), (0.7, 0.75, 0.8), (0.8, 0.65, 0.6)]))
    wall_tex = TEX["brick"] if rng.uniform() < 0.6 else -1
    corners = [
        np.array([cx - half, 0, cz + half]),
        np.array([cx + half, 0, cz + half]),
        np.array([cx + half, 0, cz - half]),
        np.array([cx - half, 0, cz - half]),
    ]
    up = np.array([0, wall_h, 0.0])
    for i in range(4):
        a, b = corners[i], corners[(i + 1) % 4]
        parts.append(quad(a, b - a, up, wall_color, wall_tex, (1.2, 1.2)))  # faces inward
    parts.append(quad([cx - half, wall_h, cz - half], [size, 0, 0], [0, 0, size], _tint(rng, (0.9, 0.9, 0.88), 0.05)))
    # Posters on the walls (photographs), one or two per wall.
    for i in range(4):
        a, b = corners[i], corners[(i + 1) % 4]
        along = (b - a) / np.linalg.norm(b - a)
        inward = np.array([cx, 0.0, cz]) - (a + b) / 2
        inward /= np.linalg.norm(inward)
        for _ in range(rng.integers(1, 3)):
            w, h = rng.uniform(0.6, 1.4), rng.uniform(0.5, 1.0)
            start = (
                a + along * rng.uniform(0.5, size - w - 0.5) + np.array([0, rng.uniform(0.9, 1.6), 0]) + 0.01 * inward
            )
            tex = TEX[POSTERS[rng.integers(len(POSTERS))]]
            parts.append(quad(start, along * w, np.array([0, h, 0.0]), (1, 1, 1), tex, (w, h), cell=w))
    # Furniture along the walls, away from the person's region and from the camera's line of sight to it.
    path_xz = person_path[:, [0, 2]] if person_path is not None else np.array([[cx, cz]])
    targets = path_xz[:: max(1, len(path_xz) // 20)]
    for _ in range(rng.integers(2, 5)):
        for _attempt in range(20):
            px, pz = rng.uniform(cx - half + 0.6, cx + half - 0.6), rng.uniform(cz - half + 0.6, cz + half - 0.6)
            inside = xmin - 0.8 < px < xmax + 0.8 and zmin - 0.8 < pz < zmax + 0.8
            near_cam = np.hypot(px - camera_position[0], pz - camera_position[2]) < 1.5
            if not inside and not near_cam and not _in_view_corridor(np.array([px, pz]), camera_position, targets):
                break
        else:
            continue
        dims = rng.uniform([0.4, 0.4, 0.4], [1.6, 1.2, 0.9])
        parts.append(box([px, 0, pz], dims, _tint(rng, (0.45, 0.35, 0.25), 0.2), yaw=rng.uniform(0, np.pi)))
    occluders: tuple[str, ...] = ()
    if occluder is not None:
        target = person_path[len(person_path) // 2] if person_path is not None else np.array([cx, 0.0, cz])
        to_person = target - camera_position
        to_person[1] = 0
        dist = np.linalg.norm(to_person)
        direction = to_person / max(dist, 1e-9)
        yaw = np.arctan2(direction[0], direction[2])
        if occluder == "table":
            spot = camera_position + direction * (dist - 0.9)
            spot[1] = 0
            parts.append(box(spot, [1.6, 0.78, 0.7], _tint(rng, (0.5, 0.35, 0.2), 0.1), yaw=yaw))
        elif occluder == "pillar":
            # Off the sight line by about a third of a body width, so it hides part of the person only.
            side = np.array([direction[2], 0.0, -direction[0]]) * rng.choice([-1, 1])
            spot = camera_position + direction * (dist * 0.6) + side * 0.32
            spot[1] = 0
            parts.append(box(spot, [0.45, 2.8, 0.45], _tint(rng, (0.8, 0.8, 0.78), 0.1), TEX["brick"], yaw=yaw))
        else:
            raise ValueError(f"unknown occluder {occluder!r}")
        occluders = (occluder,)
    light = np.array([rng.uniform(-0.5, 0.5), 1.0, rng.uniform(-0.8, -0.2)])  # toward the light: above, camera side
    return Scene(mesh=concat_meshes(parts), textures=load_textures(), light=light, occluders=occluders)
