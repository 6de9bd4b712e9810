"""BVH (Biovision hierarchy) files: read, write, forward kinematics.

Conventions of the format, as this module reads them:
- Each joint's local transform is a translation then the rotations of its channels, in the order listed:
  ``CHANNELS 3 Zrotation Yrotation Xrotation`` means ``R = Rz(z) @ Ry(y) @ Rx(x)`` (angles in degrees).
- Position channels (usually on the root only) are added to the joint's OFFSET.
- World transforms chain from the root: ``G_j = G_parent(j) @ [R_j | offset_j + position_j]``.
- Units are the file's own (CMU's files are in inches-like units); callers convert.
"""

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from monocap.errors import InputFileError

_AXES = {"X": 0, "Y": 1, "Z": 2}
_CHANNELS = ("Xposition", "Yposition", "Zposition", "Xrotation", "Yrotation", "Zrotation")


class BvhError(InputFileError):
    """A BVH file is missing, truncated or malformed; the message names the file and the reason."""


@dataclass(frozen=True)
class BvhClip:
    """One BVH file.

    names: (J,) joint names, in file order (parents before children); end sites are not joints.
    parents: (J,) parent index of each joint, -1 for the root.
    offsets: (J, 3) rest offset of each joint from its parent, file units.
    channels: per joint, its channel names in file order.
    end_sites: (E, 3) offsets of the End Site points; ``end_parents``: (E,) their joints.
    frame_time: seconds per frame.
    motion: (F, C) channel values per frame (C = total channels), degrees and file units.
    """

    names: tuple[str, ...]
    parents: np.ndarray
    offsets: np.ndarray
    channels: tuple[tuple[str, ...], ...]
    end_sites: np.ndarray
    end_parents: np.ndarray
    frame_time: float
    motion: np.ndarray

    @property
    def num_frames(self) -> int:
        return len(self.motion)

    @property
    def fps(self) -> float:
        return 1.0 / self.frame_time


def _axis_rotation(axis: int, degrees: np.ndarray) -> np.ndarray:
    """(F,) angles in degrees -> (F, 3, 3) rotations about a coordinate axis."""
    a = np.deg2rad(degrees)
    c, s = np.cos(a), np.sin(a)
    out = np.zeros((len(a), 3, 3))
    i, j = (axis + 1) % 3, (axis + 2) % 3  # cyclic, so that Ry(+a) takes z towards x
    out[:, axis, axis] = 1.0
    out[:, i, i], out[:, i, j], out[:, j, i], out[:, j, j] = c, -s, s, c
    return out


def read_bvh(path: str | Path) -> BvhClip:
    """Parse a BVH file (``.bvh``, or xz-compressed ``.bvh.xz``); raises :class:`BvhError` naming the file and
    what is wrong."""
    import lzma

    path = Path(path)
    if not path.is_file():
        raise BvhError(f"{path}: no such BVH file")
    try:
        if path.suffix == ".xz":
            with lzma.open(path, "rt", errors="strict") as f:
                text = f.read()
        else:
            text = path.read_text(errors="strict")
    except (OSError, UnicodeDecodeError, lzma.LZMAError, EOFError) as err:
        raise BvhError(f"{path}: cannot read: {err}") from err
    head, sep, tail = text.partition("MOTION")
    if not sep:
        raise BvhError(f"{path}: no MOTION section (truncated or not a BVH file)")
    tokens = head.split()
    if not tokens or tokens[0] != "HIERARCHY":
        raise BvhError(f"{path}: does not start with HIERARCHY")
    names: list[str] = []
    parents: list[int] = []
    offsets: list[list[float]] = []
    channels: list[tuple[str, ...]] = []
    end_sites: list[list[float]] = []
    end_parents: list[int] = []
    stack: list[int] = []
    pos = 1

    def take(n: int = 1) -> list[str]:
        nonlocal pos
        if pos + n > len(tokens):
            raise BvhError(f"{path}: hierarchy ends early")
        out = tokens[pos : pos + n]
        pos += n
        return out

    def floats(values: list[str]) -> list[float]:
        try:
            return [float(v) for v in values]
        except ValueError as err:
            raise BvhError(f"{path}: bad number in hierarchy: {err}") from err

    while pos < len(tokens):
        (tok,) = take()
        if tok in ("ROOT", "JOINT"):
            if tok == "ROOT" and names:
                raise BvhError(f"{path}: more than one ROOT")
            (name,) = take()
            if take() != ["{"]:
                raise BvhError(f"{path}: expected '{{' after {tok} {name}")
            parents.append(stack[-1] if stack else -1)
            names.append(name)
            stack.append(len(names) - 1)
            if take() != ["OFFSET"]:
                raise BvhError(f"{path}: expected OFFSET in {name}")
            offsets.append(floats(take(3)))
            if take() != ["CHANNELS"]:
                raise BvhError(f"{path}: expected CHANNELS in {name}")
            (count,) = take()
            chans = tuple(take(int(count)))
            if any(c not in _CHANNELS for c in chans):
                raise BvhError(f"{path}: unknown channel in {name}: {chans}")
            channels.append(chans)
        elif tok == "End":
            take()  # "Site"
            if take() != ["{"] or take() != ["OFFSET"]:
                raise BvhError(f"{path}: malformed End Site")
            if not stack:
                raise BvhError(f"{path}: End Site outside any joint")
            end_sites.append(floats(take(3)))
            end_parents.append(stack[-1])
            if take() != ["}"]:
                raise BvhError(f"{path}: End Site not closed")
        elif tok == "}":
            if not stack:
                raise BvhError(f"{path}: unbalanced '}}'")
            stack.pop()
        else:
            raise BvhError(f"{path}: unexpected token {tok!r} in hierarchy")
    if stack or not names:
        raise BvhError(f"{path}: hierarchy is empty or not closed")

    lines = [ln for ln in tail.strip().splitlines() if ln.strip()]
    if len(lines) < 2 or not lines[0].startswith("Frames:") or not lines[1].startswith("Frame Time:"):
        raise BvhError(f"{path}: MOTION lacks 'Frames:' and 'Frame Time:'")
    try:
        n_frames = int(lines[0].split(":")[1])
        frame_time = float(lines[1].split(":")[1])
    except ValueError as err:
        raise BvhError(f"{path}: bad Frames or Frame Time: {err}") from err
    if frame_time <= 0:
        raise BvhError(f"{path}: Frame Time must be positive, got {frame_time}")
    n_channels = sum(len(c) for c in channels)
    rows = lines[2:]
    if len(rows) < n_frames:
        raise BvhError(f"{path}: truncated: 'Frames: {n_frames}' but {len(rows)} rows of motion")
    split = [row.split() for row in rows[:n_frames]]
    bad = next((i for i, r in enumerate(split) if len(r) != n_channels), None)
    if bad is not None:
        raise BvhError(f"{path}: motion row {bad} does not have {n_channels} values")
    try:
        motion = np.array(split, dtype=np.float64).reshape(n_frames, n_channels)
    except ValueError as err:
        raise BvhError(f"{path}: bad number in motion: {err}") from err
    if not np.isfinite(motion).all():
        raise BvhError(f"{path}: motion holds NaN or infinite values")
    return BvhClip(
        names=tuple(names),
        parents=np.array(parents, dtype=np.int64),
        offsets=np.array(offsets, dtype=np.float64),
        channels=tuple(channels),
        end_sites=np.array(end_sites, dtype=np.float64).reshape(-1, 3),
        end_parents=np.array(end_parents, dtype=np.int64),
        frame_time=frame_time,
        motion=motion,
    )


def write_bvh(path: str | Path, clip: BvhClip, decimals: int = 6) -> Path:
    """Write ``clip`` as a BVH file (tabs, ``decimals`` decimals; xz-compressed when the name ends in ``.xz``)."""
    path = Path(path)
    children: dict[int, list[int]] = {}
    for j, p in enumerate(clip.parents):
        children.setdefault(int(p), []).append(j)
    ends: dict[int, list[np.ndarray]] = {}
    for off, p in zip(clip.end_sites, clip.end_parents, strict=True):
        ends.setdefault(int(p), []).append(off)
    out = ["HIERARCHY"]

    def fmt(v) -> str:
        return " ".join(f"{x:.{decimals}f}" for x in v)

    def emit(j: int, depth: int) -> None:
        pad = "\t" * depth
        out.append(f"{pad}{'ROOT' if clip.parents[j] < 0 else 'JOINT'} {clip.names[j]}")
        out.append(pad + "{")
        out.append(f"{pad}\tOFFSET {fmt(clip.offsets[j])}")
        out.append(f"{pad}\tCHANNELS {len(clip.channels[j])} {' '.join(clip.channels[j])}")
        for c in children.get(j, []):
            emit(c, depth + 1)
        for off in ends.get(j, []):
            out.extend([f"{pad}\tEnd Site", pad + "\t{", f"{pad}\t\tOFFSET {fmt(off)}", pad + "\t}"])
        out.append(pad + "}")

    emit(0, 0)
    # Motion columns follow the order in which the joints appear in the file (depth first).
    order: list[int] = []

    def visit(j: int) -> None:
        order.append(j)
        for c in children.get(j, []):
            visit(c)

    visit(0)
    starts = np.cumsum([0] + [len(c) for c in clip.channels])
    columns = np.concatenate([np.arange(starts[j], starts[j + 1]) for j in order]).astype(int)
    out += ["MOTION", f"Frames: {clip.num_frames}", f"Frame Time: {clip.frame_time:.7f}"]
    out += [fmt(row) for row in clip.motion[:, columns]]
    text = "\n".join(out) + "\n"
    if path.suffix == ".xz":
        import lzma

        with lzma.open(path, "wt", preset=9) as f:
            f.write(text)
    else:
        path.write_text(text)
    return path


def prune_bvh(clip: BvhClip, keep: set[int] | list[int]) -> BvhClip:
    """The clip with only the joints ``keep`` (indices) and their ancestors; the motion of every kept joint is
    unchanged. A kept joint left without children gets one End Site where its first child was (so the
    direction of the bone it starts is kept); end sites of kept joints stay."""
    kept = set()
    for j in keep:
        while j >= 0 and j not in kept:
            kept.add(int(j))
            j = int(clip.parents[j])
    order = sorted(kept)  # parents come before children in file order
    new_index = {j: i for i, j in enumerate(order)}
    ends = [(new_index[int(p)], off) for off, p in zip(clip.end_sites, clip.end_parents, strict=True) if p in kept]
    for j in order:
        children = [k for k in range(len(clip.names)) if clip.parents[k] == j]
        if children and not any(k in kept for k in children) and not any(p == new_index[j] for p, _ in ends):
            ends.append((new_index[j], clip.offsets[children[0]]))
    starts = np.cumsum([0] + [len(c) for c in clip.channels])
    columns = np.concatenate([np.arange(starts[j], starts[j + 1]) for j in order]).astype(int)
    return BvhClip(
        names=tuple(clip.names[j] for j in order),
        parents=np.array([new_index.get(int(clip.parents[j]), -1) for j in order]),
        offsets=clip.offsets[order],
        channels=tuple(clip.channels[j] for j in order),
        end_sites=np.array([off for _, off in ends]).reshape(-1, 3),
        end_parents=np.array([p for p, _ in ends], dtype=int),
        frame_time=clip.frame_time,
        motion=clip.motion[:, columns],
    )


def bvh_local_transforms(clip: BvhClip) -> tuple[np.ndarray, np.ndarray]:
    """Per frame and joint, the local rotation (F, J, 3, 3) and translation (F, J, 3) from the channels."""
    f, j = clip.num_frames, len(clip.names)
    rot = np.tile(np.eye(3), (f, j, 1, 1))
    trans = np.tile(clip.offsets, (f, 1, 1))
    col = 0
    for k, chans in enumerate(clip.channels):
        for name in chans:
            values = clip.motion[:, col]
            col += 1
            axis = _AXES[name[0]]
            if name.endswith("position"):
                trans[:, k, axis] += values
            else:
                rot[:, k] = rot[:, k] @ _axis_rotation(axis, values)
    return rot, trans


def bvh_forward_kinematics(clip: BvhClip) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """World rotations (F, J, 3, 3), joint positions (F, J, 3) and end-site positions (F, E, 3), file units."""
    rot, trans = bvh_local_transforms(clip)
    g_rot = np.empty_like(rot)
    g_pos = np.empty_like(trans)
    for k, p in enumerate(clip.parents):
        if p < 0:
            g_rot[:, k], g_pos[:, k] = rot[:, k], trans[:, k]
        else:
            g_rot[:, k] = g_rot[:, p] @ rot[:, k]
            g_pos[:, k] = g_pos[:, p] + np.einsum("fij,fj->fi", g_rot[:, p], trans[:, k])
    ends = g_pos[:, clip.end_parents] + np.einsum("feij,ej->fei", g_rot[:, clip.end_parents], clip.end_sites)
    return g_rot, g_pos, ends
