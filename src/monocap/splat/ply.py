"""The standard 3DGS ``.ply`` layout (as written by the reference implementation and read by splat viewers).

One ``vertex`` element, binary little-endian float32 properties, in this order: ``x y z nx ny nz f_dc_0..2
f_rest_0..(3(K-1)-1) opacity scale_0..2 rot_0..3``. Stored values are 3DGS's raw parameters: opacity as a
logit, scales as natural logs, the rotation as an unnormalised quaternion (w, x, y, z), colours as SH
coefficients with ``f_rest`` channel-major (all of red's higher bases, then green's, then blue's). Normals
are written as zeros and ignored on reading.
"""

from pathlib import Path

import numpy as np
import torch

from monocap.errors import FormatError, InputFileError
from monocap.splat.gaussians import Gaussians
from monocap.splat.sh import rgb_to_sh_dc, sh_degree_of

_EPS = 1e-7


def _property_names(num_bases: int) -> list[str]:
    names = ["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2"]
    names += [f"f_rest_{i}" for i in range(3 * (num_bases - 1))]
    return [*names, "opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3"]


def save_ply(gaussians: Gaussians, path: Path) -> None:
    """Write ``gaussians`` (RGB colours become degree-0 SH) to ``path``, atomically."""
    g = gaussians
    sh = rgb_to_sh_dc(g.colors) if g.colors.dim() == 2 else g.colors
    sh = sh.detach().cpu().double().numpy()
    n, k = sh.shape[:2]
    opac = g.opacities.detach().cpu().double().numpy().clip(_EPS, 1 - _EPS)
    columns = [
        g.means.detach().cpu().double().numpy(),
        np.zeros((n, 3)),
        sh[:, 0],
        sh[:, 1:].transpose(0, 2, 1).reshape(n, -1),  # channel-major f_rest
        np.log(opac / (1 - opac))[:, None],
        np.log(g.scales.detach().cpu().double().numpy().clip(_EPS)),
        g.quats.detach().cpu().double().numpy(),
    ]
    data = np.concatenate(columns, axis=1).astype("<f4")
    names = _property_names(k)
    header = "ply\nformat binary_little_endian 1.0\n" + f"element vertex {n}\n"
    header += "".join(f"property float {name}\n" for name in names) + "end_header\n"
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        f.write(header.encode("ascii"))
        f.write(data.tobytes())
    tmp.replace(path)


_TYPES = {"float": "<f4", "float32": "<f4", "double": "<f8", "float64": "<f8", "uchar": "u1", "uint8": "u1",
          "int": "<i4", "int32": "<i4", "uint": "<u4", "uint32": "<u4", "short": "<i2", "ushort": "<u2",
          "char": "i1", "int8": "i1", "int16": "<i2", "uint16": "<u2"}  # fmt: skip


def load_ply(path: Path) -> Gaussians:
    """Read a 3DGS ``.ply`` (binary little-endian; other vertex properties are ignored)."""
    path = Path(path)
    if not path.is_file():
        raise InputFileError(f"{path}: no such file")
    raw = path.read_bytes()
    end = raw.find(b"end_header\n")
    if not raw.startswith(b"ply\n") or end < 0:
        raise FormatError(f"{path}: not a PLY file (no 'ply' magic or no end_header)")
    lines = raw[:end].decode("ascii", errors="replace").splitlines()
    if "format binary_little_endian 1.0" not in lines:
        raise FormatError(f"{path}: only binary little-endian PLY is supported")
    n, fields, in_vertex = None, [], False
    for line in lines:
        parts = line.split()
        if parts[:1] == ["element"]:
            in_vertex = parts[1] == "vertex"
            if in_vertex:
                n = int(parts[2])
            elif n is None:
                raise FormatError(f"{path}: the vertex element must come first")
        elif parts[:1] == ["property"] and in_vertex:
            if parts[1] == "list" or parts[1] not in _TYPES:
                raise FormatError(f"{path}: unsupported vertex property: {line}")
            fields.append((parts[2], _TYPES[parts[1]]))
    if n is None:
        raise FormatError(f"{path}: no vertex element")
    dtype = np.dtype(fields)
    body = raw[end + len(b"end_header\n") :]
    if len(body) < n * dtype.itemsize:
        raise FormatError(f"{path}: truncated ({len(body)} bytes of data, {n * dtype.itemsize} expected)")
    v = np.frombuffer(body, dtype=dtype, count=n)
    names = set(dtype.names)
    need = ["x", "y", "z", "f_dc_0", "f_dc_1", "f_dc_2", "opacity", "scale_0", "scale_1", "scale_2", "rot_0",
            "rot_1", "rot_2", "rot_3"]  # fmt: skip
    missing = [k for k in need if k not in names]
    if missing:
        raise FormatError(f"{path}: not a 3DGS splat file, missing properties {missing}")
    n_rest = sum(1 for k in names if k.startswith("f_rest_"))
    if n_rest % 3:
        raise FormatError(f"{path}: {n_rest} f_rest properties is not a multiple of 3")
    k = n_rest // 3 + 1
    sh_degree_of(k)

    def cols(keys):
        return torch.from_numpy(np.stack([v[key].astype(np.float32) for key in keys], axis=1))

    dc = cols(["f_dc_0", "f_dc_1", "f_dc_2"])
    rest = cols([f"f_rest_{i}" for i in range(n_rest)]).reshape(n, 3, k - 1).transpose(1, 2) if k > 1 else None
    sh = dc[:, None] if rest is None else torch.cat([dc[:, None], rest], dim=1)
    return Gaussians(
        means=cols(["x", "y", "z"]),
        quats=cols(["rot_0", "rot_1", "rot_2", "rot_3"]),
        scales=torch.exp(cols(["scale_0", "scale_1", "scale_2"])),
        opacities=torch.sigmoid(cols(["opacity"])[:, 0]),
        colors=sh.contiguous(),
    )
