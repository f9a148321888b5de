"""Triangle meshes and their colours from COLLADA (``.dae``) files, for MuJoCo.

MuJoCo loads STL, OBJ and MSH meshes but not COLLADA, the format of the visual meshes of
both arms' URDFs (example-robot-data's Panda, franky-sim's FR3). This reader takes what a
renderer needs from a ``.dae``: the triangles of every ``<geometry>`` placed by the
``<visual_scene>``'s node transforms (``<matrix>``, ``<translate>``, ``<rotate>``,
``<scale>``), in metres (``<unit meter>``), Z up, grouped by the diffuse colour of their
material. Polygons (``<polylist>``, ``<polygons>``) are split into triangle fans; lines,
textures and normals are ignored (MuJoCo recomputes normals).
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cadelac.errors import CadelacError

_NS = "{http://www.collada.org/2005/11/COLLADASchema}"
_DEFAULT_RGBA = (0.9, 0.9, 0.9, 1.0)


class MeshFileError(CadelacError):
    """A mesh file that cannot be read."""


@dataclass(frozen=True)
class MeshPart:
    """Triangles of one colour: ``vertices`` (n, 3) [m], ``faces`` (m, 3) indices, ``rgba``."""

    vertices: np.ndarray
    faces: np.ndarray
    rgba: tuple[float, float, float, float]


def _floats(text: str | None) -> np.ndarray:
    return np.array((text or "").split(), dtype=float)


def _ints(text: str | None) -> np.ndarray:
    return np.array((text or "").split(), dtype=np.int64)


def _node_transform(node: ET.Element) -> np.ndarray:
    """The 4x4 transform of a ``<node>`` (its child transforms applied in document order)."""
    T = np.eye(4)
    for child in node:
        tag = child.tag.removeprefix(_NS)
        v = _floats(child.text)
        M = np.eye(4)
        if tag == "matrix" and v.size == 16:
            M = v.reshape(4, 4)
        elif tag == "translate" and v.size == 3:
            M[:3, 3] = v
        elif tag == "scale" and v.size == 3:
            M[:3, :3] = np.diag(v)
        elif tag == "rotate" and v.size == 4:
            axis = v[:3] / max(float(np.linalg.norm(v[:3])), 1e-12)
            a = np.deg2rad(v[3])
            K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
            M[:3, :3] = np.eye(3) + np.sin(a) * K + (1 - np.cos(a)) * K @ K
        else:
            continue
        T = T @ M
    return T


def _colours(root: ET.Element) -> dict[str, tuple[float, float, float, float]]:
    """Material id -> diffuse RGBA (through its effect)."""
    effects: dict[str, tuple[float, float, float, float]] = {}
    for eff in root.iter(f"{_NS}effect"):
        col = eff.find(f".//{_NS}diffuse/{_NS}color")
        if col is not None:
            v = _floats(col.text)
            if v.size >= 3:
                rgba = (*v[:3].tolist(), float(v[3]) if v.size > 3 else 1.0)
                effects[eff.get("id", "")] = (rgba[0], rgba[1], rgba[2], rgba[3])
    out = {}
    for mat in root.iter(f"{_NS}material"):
        inst = mat.find(f"{_NS}instance_effect")
        if inst is not None:
            url = inst.get("url", "").lstrip("#")
            if url in effects:
                out[mat.get("id", "")] = effects[url]
    return out


def _geometry(geom: ET.Element, path: Path) -> list[tuple[np.ndarray, np.ndarray, str]]:
    """(positions (n, 3), triangles (m, 3), material symbol) of each primitive of a mesh."""
    mesh = geom.find(f"{_NS}mesh")
    if mesh is None:
        return []
    sources: dict[str, np.ndarray] = {}
    for src in mesh.findall(f"{_NS}source"):
        arr = src.find(f"{_NS}float_array")
        acc = src.find(f".//{_NS}accessor")
        if arr is None:
            continue
        stride = int(acc.get("stride", "3")) if acc is not None else 3
        v = _floats(arr.text)
        sources[src.get("id", "")] = v[: v.size - v.size % stride].reshape(-1, stride)
    verts = mesh.find(f"{_NS}vertices")
    vid, positions = "", None
    if verts is not None:
        vid = verts.get("id", "")
        for inp in verts.findall(f"{_NS}input"):
            if inp.get("semantic") == "POSITION":
                positions = sources.get(inp.get("source", "").lstrip("#"))
    out = []
    for prim in mesh:
        tag = prim.tag.removeprefix(_NS)
        if tag not in ("triangles", "polylist", "polygons"):
            continue
        inputs = prim.findall(f"{_NS}input")
        stride = 1 + max((int(i.get("offset", "0")) for i in inputs), default=0)
        offset = None
        pos = positions
        for inp in inputs:
            ref = inp.get("source", "").lstrip("#")
            if inp.get("semantic") == "VERTEX" and ref == vid:
                offset = int(inp.get("offset", "0"))
            elif inp.get("semantic") == "POSITION":
                offset, pos = int(inp.get("offset", "0")), sources.get(ref)
        if offset is None or pos is None or pos.shape[1] < 3:
            raise MeshFileError(f"{path}: a <{tag}> without vertex positions")
        if tag == "polygons":
            idx_list = [_ints(p.text)[offset::stride] for p in prim.findall(f"{_NS}p")]
            counts = np.array([len(i) for i in idx_list], dtype=np.int64)
            idx = np.concatenate(idx_list) if idx_list else np.zeros(0, np.int64)
        else:
            p = prim.find(f"{_NS}p")
            idx = _ints(p.text if p is not None else "")[offset::stride]
            if tag == "triangles":
                counts = np.full(idx.size // 3, 3, dtype=np.int64)
            else:
                counts = _ints(prim.findtext(f"{_NS}vcount"))
        if counts.sum() != idx.size:
            raise MeshFileError(f"{path}: a <{tag}> whose index count does not match")
        if np.all(counts == 3):
            tris = idx.reshape(-1, 3)
        else:  # fans (v0, vi, vi+1) of each polygon
            starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
            rows = [
                (idx[s], idx[s + i], idx[s + i + 1])
                for s, c in zip(starts, counts, strict=True)
                for i in range(1, int(c) - 1)
            ]
            tris = np.array(rows, dtype=np.int64).reshape(-1, 3)
        if tris.size and (tris.max() >= pos.shape[0] or tris.min() < 0):
            raise MeshFileError(f"{path}: a triangle index beyond the vertex list")
        out.append((pos[:, :3], tris, prim.get("material", "")))
    return out


def read_collada(path: Path) -> list[MeshPart]:
    """The triangles of ``path`` in the file's scene, one :class:`MeshPart` per colour.

    Raises:
        MeshFileError: the file is missing, not XML, or has malformed primitives.
    """
    try:
        root = ET.parse(path).getroot()
    except (OSError, ET.ParseError) as exc:
        raise MeshFileError(f"{path}: cannot read the COLLADA mesh ({exc})") from None
    unit = root.find(f"{_NS}asset/{_NS}unit")
    meter = float(unit.get("meter", "1")) if unit is not None else 1.0
    up = (root.findtext(f"{_NS}asset/{_NS}up_axis") or "Z_UP").strip()
    base = np.eye(4)
    base[:3, :3] *= meter
    if up == "Y_UP":  # to Z up: (x, y, z) -> (x, -z, y)
        base = np.array([[1, 0, 0, 0], [0, 0, -1, 0], [0, 1, 0, 0], [0, 0, 0, 1]]) @ base
    colours = _colours(root)
    geoms = {g.get("id", ""): g for g in root.iter(f"{_NS}geometry")}

    by_colour: dict[tuple[float, float, float, float], list[tuple[np.ndarray, np.ndarray]]] = {}

    def visit(node: ET.Element, T: np.ndarray) -> None:
        T = T @ _node_transform(node)
        for inst in node.findall(f"{_NS}instance_geometry"):
            g = geoms.get(inst.get("url", "").lstrip("#"))
            if g is None:
                continue
            binding = {
                m.get("symbol", ""): m.get("target", "").lstrip("#")
                for m in inst.iter(f"{_NS}instance_material")
            }
            for pos, tris, symbol in _geometry(g, path):
                rgba = colours.get(binding.get(symbol, symbol), _DEFAULT_RGBA)
                world = pos @ T[:3, :3].T + T[:3, 3]
                by_colour.setdefault(rgba, []).append((world, tris))
        for child in node.findall(f"{_NS}node"):
            visit(child, T)

    scenes = list(root.iter(f"{_NS}visual_scene"))
    if scenes:
        for node in scenes[0].findall(f"{_NS}node"):
            visit(node, base)
    else:  # no scene: every geometry as it is
        for g in geoms.values():
            for pos, tris, _ in _geometry(g, path):
                by_colour.setdefault(_DEFAULT_RGBA, []).append((pos @ base[:3, :3].T, tris))
    parts = []
    for rgba, chunks in by_colour.items():
        offsets = np.cumsum([0] + [c[0].shape[0] for c in chunks[:-1]])
        v = np.concatenate([c[0] for c in chunks]).astype(np.float32)
        f = np.concatenate([c[1] + o for c, o in zip(chunks, offsets, strict=True)])
        if f.size:
            parts.append(MeshPart(v, f.astype(np.int32), rgba))
    if not parts:
        raise MeshFileError(f"{path}: no triangles in the COLLADA mesh")
    return parts
