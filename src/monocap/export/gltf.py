"""GLB (binary glTF 2.0) export of the fitted body: a skinned mesh and its animation, for Blender and three.js.

Axes and units: glTF's own (+Y up, metres, right-handed), which are the motion's world frame. The file holds
the rest mesh of the fitted shape (``POSITION``, ``NORMAL``, triangle indices), a skeleton of nodes from the
body model's skinning rig (the fitting joints under their names, plus helper nodes where the model needs them,
e.g. Anny's toes), inverse bind matrices, four joint influences per vertex (the largest four, renormalised:
glTF viewers such as three.js read only one set), and one animation with a rotation channel per node and a
translation channel on the root (linear interpolation, the motion's frame times in seconds).

Several people (``monocap run --person all``): one skinned mesh, skeleton and set of channels per person, their
node names prefixed ``person_ID_``, in the same animation.

With the camera (``camera``), a node ``camera`` holds a glTF perspective camera (vertical field of view and
aspect ratio from K and the image size), placed and animated as the shot was filmed: glTF cameras look down
their -Z with +Y up, so the node's rotation is the camera-to-world rotation of the OpenCV camera (x right,
y down, z forward) turned half a turn about its x axis; a static camera gets one pose, a moving one a
translation and a rotation channel.
"""

import json
import struct
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch
from scipy.spatial.transform import Rotation

from monocap.body.base import BodyModel
from monocap.errors import ShapeError
from monocap.export.bvh import check_motion_model
from monocap.types import Camera, Motion

_FLOAT, _USHORT, _UINT = 5126, 5123, 5125
_ARRAY_BUFFER, _ELEMENT_ARRAY_BUFFER = 34962, 34963
_INFLUENCES = 4


class _Builder:
    """Collects buffer views and accessors into one binary buffer."""

    def __init__(self) -> None:
        self.blob = bytearray()
        self.views: list[dict] = []
        self.accessors: list[dict] = []

    def add(self, data: np.ndarray, kind: str, component: int, target: int | None = None, bounds=False) -> int:
        raw = np.ascontiguousarray(data).tobytes()
        view = {"buffer": 0, "byteOffset": len(self.blob), "byteLength": len(raw)}
        if target is not None:
            view["target"] = target
        self.blob += raw + b"\0" * (-len(raw) % 4)
        self.views.append(view)
        acc = {"bufferView": len(self.views) - 1, "componentType": component, "count": len(data), "type": kind}
        if bounds:
            flat = data.reshape(len(data), -1)
            acc["min"] = [float(v) for v in flat.min(axis=0)]
            acc["max"] = [float(v) for v in flat.max(axis=0)]
        self.accessors.append(acc)
        return len(self.accessors) - 1


def top_influences(weights: np.ndarray, k: int = _INFLUENCES) -> tuple[np.ndarray, np.ndarray]:
    """(V, N) weights -> (V, k) node indices (uint16) and their weights renormalised to sum to 1 (float32)."""
    idx = np.argsort(-weights, axis=1, kind="stable")[:, :k]
    w = np.take_along_axis(weights, idx, axis=1)
    w = np.where(w < 1e-6, 0.0, w)
    w = w / w.sum(axis=1, keepdims=True)
    idx = np.where(w > 0, idx, 0)  # glTF: an unused influence names joint 0
    return idx.astype(np.uint16), w.astype(np.float32)


def _add_person(b: _Builder, motion: Motion, model: BodyModel, times: int, first_node: int, prefix: str) -> dict:
    """One person's skinned mesh, skeleton nodes (numbered from ``first_node``, names after ``prefix``) and
    animation channels, into ``b``: {"nodes", "roots", "mesh", "skin", "samplers", "channels"}."""
    from monocap.render.raster import vertex_normals

    check_motion_model(motion, model)
    shape = motion.shape[0]
    rig = model.skin_rig(shape)
    with torch.no_grad():
        rest = model(model.zero_pose(1), torch.as_tensor(shape[None], dtype=model.dtype), with_vertices=True)
    verts = rest.vertices[0].double().numpy()
    faces = model.faces
    joints, weights = top_influences(rig.weights)
    n = len(rig.names)
    position = b.add(verts.astype(np.float32), "VEC3", _FLOAT, _ARRAY_BUFFER, bounds=True)
    normal = b.add(vertex_normals(verts, faces).astype(np.float32), "VEC3", _FLOAT, _ARRAY_BUFFER)
    joint_acc = b.add(joints, "VEC4", _USHORT, _ARRAY_BUFFER)
    weight_acc = b.add(weights, "VEC4", _FLOAT, _ARRAY_BUFFER)
    indices = b.add(faces.reshape(-1).astype(np.uint32), "SCALAR", _UINT, _ELEMENT_ARRAY_BUFFER)
    ibm = np.tile(np.eye(4), (n, 1, 1))
    ibm[:, :3, 3] = -rig.rest
    ibm_acc = b.add(ibm.transpose(0, 2, 1).reshape(n, 16).astype(np.float32), "MAT4", _FLOAT)  # column-major

    t = motion.num_frames
    quats = Rotation.from_rotvec(motion.pose.reshape(-1, 3)).as_quat().reshape(t, -1, 4)  # x, y, z, w
    samplers, channels = [], []
    for node in range(n):
        q = quats[:, rig.rotation_source[node]]
        q = q / np.linalg.norm(q, axis=1, keepdims=True)
        samplers.append({"input": times, "output": b.add(q.astype(np.float32), "VEC4", _FLOAT)})
        channels.append({"sampler": len(samplers) - 1, "target": {"node": first_node + node, "path": "rotation"}})
    samplers.append({"input": times, "output": b.add(motion.translation.astype(np.float32), "VEC3", _FLOAT)})
    channels.append({"sampler": len(samplers) - 1, "target": {"node": first_node, "path": "translation"}})
    nodes = []
    for node in range(n):
        p = rig.parents[node]
        offset = rig.rest[node] - (rig.rest[p] if p >= 0 else 0.0)
        entry = {"name": prefix + rig.names[node], "translation": [float(v) for v in offset]}
        kids = [first_node + c for c in range(n) if rig.parents[c] == node]
        if kids:
            entry["children"] = kids
        nodes.append(entry)
    mesh = {
        "name": prefix + "body",
        "primitives": [
            {
                "attributes": {"POSITION": position, "NORMAL": normal, "JOINTS_0": joint_acc, "WEIGHTS_0": weight_acc},
                "indices": indices,
                "mode": 4,
            }
        ],
    }
    skin = {"joints": [first_node + j for j in range(n)], "inverseBindMatrices": ibm_acc, "skeleton": first_node}
    return {"nodes": nodes, "mesh": mesh, "skin": skin, "samplers": samplers, "channels": channels}


def motion_to_glb(
    motion: Motion | Sequence[Motion], model: BodyModel, camera: Camera | None = None,
    names: Sequence[str] | None = None,
) -> bytes:  # fmt: skip
    """The GLB file's bytes (with a camera node when ``camera`` is given: the module docstring). Several
    people: ``motion`` a sequence in one world frame, each a skinned mesh of its own named after ``names``
    (``person_ID_...``; one person keeps the plain names)."""
    motions = [motion] if isinstance(motion, Motion) else list(motion)
    t = motions[0].num_frames
    if any(m.num_frames != t for m in motions):
        raise ShapeError(f"every person's motion needs the same frames, got {[m.num_frames for m in motions]}")
    if names is not None and len(names) != len(motions):
        raise ShapeError(f"{len(names)} names for {len(motions)} people")
    b = _Builder()
    times = b.add((np.arange(t) / motions[0].fps).astype(np.float32), "SCALAR", _FLOAT, bounds=True)
    nodes, roots, meshes, skins, samplers, channels = [], [], [], [], [], []
    for k, m in enumerate(motions):
        prefix = "" if len(motions) == 1 else f"person_{names[k] if names is not None else k}_"
        part = _add_person(b, m, model, times, len(nodes), prefix)
        for ch in part["channels"]:
            ch["sampler"] += len(samplers)
        samplers += part["samplers"]
        channels += part["channels"]
        roots.append(len(nodes))
        nodes += part["nodes"]
        nodes.append({"name": prefix + "body", "mesh": len(meshes), "skin": len(skins)})
        roots.append(len(nodes) - 1)
        meshes.append(part["mesh"])
        skins.append(part["skin"])
    cameras = []
    if camera is not None:
        if camera.num_frames != t:
            raise ShapeError(f"camera has {camera.num_frames} frames, the motion {t}")
        width, height = camera.image_size
        yfov = 2 * np.arctan(height / 2 / camera.K[1, 1])
        cameras.append({"type": "perspective", "perspective": {"yfov": float(yfov), "aspectRatio": width / height,
                                                                "znear": 0.05, "zfar": 1000.0}})  # fmt: skip
        cam_position, cam_quat = gltf_camera_poses(camera)
        entry = {"name": "camera", "camera": 0, "translation": [float(v) for v in cam_position[0]],
                 "rotation": [float(v) for v in cam_quat[0]]}  # fmt: skip
        nodes.append(entry)
        roots.append(len(nodes) - 1)
        if not camera.static:
            samplers.append({"input": times, "output": b.add(cam_position.astype(np.float32), "VEC3", _FLOAT)})
            channels.append({"sampler": len(samplers) - 1, "target": {"node": len(nodes) - 1, "path": "translation"}})
            samplers.append({"input": times, "output": b.add(cam_quat.astype(np.float32), "VEC4", _FLOAT)})
            channels.append({"sampler": len(samplers) - 1, "target": {"node": len(nodes) - 1, "path": "rotation"}})
    doc = {
        "asset": {"version": "2.0", "generator": "monocap"},
        "scene": 0,
        "scenes": [{"nodes": roots}],
        "nodes": nodes,
        "meshes": meshes,
        "skins": skins,
        **({"cameras": cameras} if cameras else {}),
        "animations": [{"name": "motion", "samplers": samplers, "channels": channels}],
        "accessors": b.accessors,
        "bufferViews": b.views,
        "buffers": [{"byteLength": len(b.blob)}],
    }
    text = json.dumps(doc, separators=(",", ":")).encode()
    text += b" " * (-len(text) % 4)
    blob = bytes(b.blob)
    total = 12 + 8 + len(text) + 8 + len(blob)
    return b"".join([
        struct.pack("<4sII", b"glTF", 2, total),
        struct.pack("<I4s", len(text), b"JSON"), text,
        struct.pack("<I4s", len(blob), b"BIN\0"), blob,
    ])  # fmt: skip


def gltf_camera_poses(camera: Camera) -> tuple[np.ndarray, np.ndarray]:
    """(T, 3) positions and (T, 4) x, y, z, w quaternions of a glTF camera node for each frame's OpenCV pose."""
    cam_to_world = np.transpose(camera.rotation, (0, 2, 1))
    position = np.einsum("tij,tj->ti", cam_to_world, -camera.translation)
    flip = np.diag([1.0, -1.0, -1.0])  # glTF camera axes (x right, y up, looking down -z) in OpenCV's
    quat = Rotation.from_matrix(cam_to_world @ flip).as_quat()
    for i in range(1, len(quat)):  # the same hemisphere as the previous frame: interpolation takes the short way
        if quat[i] @ quat[i - 1] < 0:
            quat[i] = -quat[i]
    return position, quat


def export_glb(motion: Motion | Sequence[Motion], model: BodyModel, path: Path, camera: Camera | None = None,
               names: Sequence[str] | None = None) -> Path:  # fmt: skip
    """Write ``motion`` (one person or several, see :func:`motion_to_glb`) and ``camera`` as a GLB file to
    ``path`` (atomically); returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(motion_to_glb(motion, model, camera, names))
    tmp.replace(path)
    return path
