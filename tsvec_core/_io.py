"""Reading and writing meshes and ROI-coloured point clouds.

Two kinds of input reach the planner:

* a **triangle mesh** (OBJ, PLY with faces, STL, OFF, GLB), loaded with trimesh and cleaned
  (degenerate and duplicate faces and unreferenced vertices dropped);
* a **coloured point cloud** in the benchmark format: a PLY whose vertex element has
  ``x, y, z`` (float or double), optionally ``nx, ny, nz`` and optionally ``red, green, blue``
  (``alpha``) as uchar. The region of interest (ROI) is the **green channel**, ``roi = green/255``
  (the reference code's convention; black = background).

The PLY reader is our own (numpy, no pickle, no Open3D) so that it can name the file and the
problem for every malformed input; it reads ``ascii``, ``binary_little_endian`` and
``binary_big_endian``. Every user-caused failure raises :class:`TsvecInputError`.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

import numpy as np
import trimesh

from ._errors import TsvecInputError

MESH_EXTENSIONS = (".obj", ".ply", ".stl", ".off", ".glb")

# Bounded work: counts a file *declares* are checked before anything is parsed, against these
# caps and against the bytes the file really has (a 40 MB PLY declaring 40 M edges and 20
# vertices is refused at its header instead of being parsed for minutes).
MAX_VERTICES = 10_000_000  # vertices / faces / triangles / glTF accessor elements
MAX_OTHER_ELEMENTS = 1_000_000  # PLY elements other than vertex and face (never used)

_PLY_TYPES: dict[str, str] = {
    "char": "i1",
    "int8": "i1",
    "uchar": "u1",
    "uint8": "u1",
    "short": "i2",
    "int16": "i2",
    "ushort": "u2",
    "uint16": "u2",
    "int": "i4",
    "int32": "i4",
    "uint": "u4",
    "uint32": "u4",
    "float": "f4",
    "float32": "f4",
    "double": "f8",
    "float64": "f8",
}


@dataclasses.dataclass(frozen=True)
class ColoredCloud:
    """A point cloud with optional normals and a per-point ROI weight.

    Attributes:
        points: (P, 3) float64, in the file's frame and units.
        normals: (P, 3) float64 (as stored; not re-normalised) or ``None`` if the file has none.
        roi: (P,) float64 in [0, 1]; ``green / 255``, zeros if the file has no colour.
    """

    points: np.ndarray
    normals: np.ndarray | None
    roi: np.ndarray


# ----------------------------------------------------------------------------------------------
# PLY parsing
# ----------------------------------------------------------------------------------------------


@dataclasses.dataclass
class _PlyElement:
    name: str
    count: int
    # (name, dtype) for scalars, (name, (count_dtype, item_dtype)) for lists.
    props: list[tuple[str, str | tuple[str, str]]]

    @property
    def has_list(self) -> bool:
        return any(isinstance(t, tuple) for _, t in self.props)


@dataclasses.dataclass
class _PlyHeader:
    fmt: str  # "ascii" | "binary_little_endian" | "binary_big_endian"
    elements: list[_PlyElement]
    body_offset: int

    def element(self, name: str) -> _PlyElement | None:
        for e in self.elements:
            if e.name == name:
                return e
        return None


def _check_file(path: str | os.PathLike) -> Path:
    p = Path(path)
    if not p.exists():
        raise TsvecInputError(f"{p}: file not found")
    if not p.is_file():
        raise TsvecInputError(f"{p}: not a regular file")
    return p


def _parse_ply_header(p: Path, data: bytes) -> _PlyHeader:
    if not data.startswith(b"ply"):
        raise TsvecInputError(f"{p}: not a PLY file (missing 'ply' magic)")
    end = data.find(b"end_header")
    if end < 0:
        raise TsvecInputError(f"{p}: PLY header has no 'end_header'")
    # The body starts after the newline that ends the 'end_header' line (\n or \r\n).
    nl = data.find(b"\n", end)
    body_offset = len(data) if nl < 0 else nl + 1
    try:
        lines = data[:end].decode("ascii").splitlines()
    except UnicodeDecodeError as exc:
        raise TsvecInputError(f"{p}: PLY header is not ASCII") from exc
    fmt = None
    elements: list[_PlyElement] = []
    for raw in lines[1:]:
        tok = raw.split()
        if not tok or tok[0] in ("comment", "obj_info"):
            continue
        if tok[0] == "format":
            if len(tok) < 2 or tok[1] not in ("ascii", "binary_little_endian", "binary_big_endian"):
                raise TsvecInputError(f"{p}: unsupported PLY format line {raw!r}")
            fmt = tok[1]
        elif tok[0] == "element":
            try:
                count = int(tok[2])
            except (IndexError, ValueError) as exc:
                raise TsvecInputError(f"{p}: bad PLY element line {raw!r}") from exc
            if count < 0:
                raise TsvecInputError(f"{p}: negative element count in {raw!r}")
            elements.append(_PlyElement(tok[1], count, []))
        elif tok[0] == "property":
            if not elements:
                raise TsvecInputError(f"{p}: PLY property before any element: {raw!r}")
            if len(tok) == 5 and tok[1] == "list":
                if tok[2] not in _PLY_TYPES or tok[3] not in _PLY_TYPES:
                    raise TsvecInputError(f"{p}: unknown PLY list type in {raw!r}")
                elements[-1].props.append((tok[4], (_PLY_TYPES[tok[2]], _PLY_TYPES[tok[3]])))
            elif len(tok) == 3 and tok[1] in _PLY_TYPES:
                elements[-1].props.append((tok[2], _PLY_TYPES[tok[1]]))
            else:
                raise TsvecInputError(f"{p}: bad PLY property line {raw!r}")
        else:
            raise TsvecInputError(f"{p}: unexpected PLY header line {raw!r}")
    if fmt is None:
        raise TsvecInputError(f"{p}: PLY header has no 'format' line")
    header = _PlyHeader(fmt, elements, body_offset)
    _check_declared_ply(p, header, len(data) - body_offset)
    return header


def _check_declared_ply(p: Path, header: _PlyHeader, body_bytes: int) -> None:
    """Refuse element counts over the caps, or more than the body can hold (before parsing)."""
    need = 0
    for e in header.elements:
        cap = MAX_VERTICES if e.name in ("vertex", "face") else MAX_OTHER_ELEMENTS
        if e.count > cap:
            raise TsvecInputError(
                f"{p}: its header declares {e.count:,} '{e.name}' elements, more than the "
                f"{cap:,} accepted: decimate the file"
            )
        if header.fmt == "ascii":
            per = 2 * max(1, len(e.props))  # each value at least one digit and a separator
        else:
            per = 0
            for _, t in e.props:  # a list holds at least its count
                per += np.dtype(t[0] if isinstance(t, tuple) else t).itemsize
        need += e.count * per
    if need > body_bytes:
        counts = ", ".join(f"{e.count:,} {e.name}" for e in header.elements)
        raise TsvecInputError(
            f"{p}: truncated or corrupt PLY: its header declares {counts}, which need at least "
            f"{need:,} bytes, but the file holds {body_bytes:,} after the header"
        )


def _precheck_mesh_file(p: Path, ext: str) -> None:
    """Cheap checks of what a mesh file declares, before trimesh parses it (bounded work and
    a clear message instead of a parser's exception)."""
    with open(p, "rb") as f:
        data = f.read()
    if ext == ".off":
        _precheck_off(p, data)
    elif ext == ".stl":
        _precheck_stl(p, data)
    elif ext == ".glb":
        _precheck_glb(p, data)
    elif ext == ".obj":
        n_f = data.count(b"\nf ") + data.startswith(b"f ") + data.count(b"\nf\t")
        if n_f == 0:
            n_v = data.count(b"\nv ") + data.startswith(b"v ") + data.count(b"\nv\t")
            if n_v:
                raise TsvecInputError(
                    f"{p}: OBJ has {n_v:,} vertices and no faces (a point cloud, not a mesh): "
                    "upload a triangle mesh, or the cloud as a colored PLY"
                )
            raise TsvecInputError(f"{p}: OBJ has no vertices and no faces ('v' / 'f' lines)")


def _precheck_off(p: Path, data: bytes) -> None:
    lines = []
    for raw in data[:4096].split(b"\n"):
        ln = raw.split(b"#", 1)[0].strip()
        if ln:
            lines.append(ln)
        if len(lines) >= 2:
            break
    if not lines or not lines[0].upper().startswith((b"OFF", b"COFF", b"NOFF", b"CNOFF")):
        raise TsvecInputError(f"{p}: not an OFF file (the first line must be 'OFF')")
    first = lines[0].split()
    head = first[1:] if len(first) > 1 else (lines[1].split() if len(lines) > 1 else [])
    try:
        n_v, n_f = int(head[0]), int(head[1])
    except (IndexError, ValueError):
        raise TsvecInputError(
            f"{p}: OFF header must give the vertex, face and edge counts (e.g. 'OFF' then '8 12 0')"
        ) from None
    if n_v < 0 or n_f < 0:
        raise TsvecInputError(f"{p}: OFF header declares negative counts ({n_v}, {n_f})")
    if n_v > MAX_VERTICES or n_f > MAX_VERTICES:
        raise TsvecInputError(
            f"{p}: OFF header declares {n_v:,} vertices and {n_f:,} faces, more than the "
            f"{MAX_VERTICES:,} accepted: decimate the mesh"
        )
    need = 6 * n_v + 8 * n_f  # "0 0 0\n", "3 0 1 2\n"
    if need > len(data):
        raise TsvecInputError(
            f"{p}: truncated OFF: its header declares {n_v:,} vertices and {n_f:,} faces "
            f"(at least {need:,} bytes), the file has {len(data):,}"
        )


def _precheck_stl(p: Path, data: bytes) -> None:
    if len(data) < 84:
        if data.lstrip().lower().startswith(b"solid"):
            return  # a short ASCII STL; trimesh decides
        raise TsvecInputError(f"{p}: too short for an STL file ({len(data)} bytes)")
    n = int.from_bytes(data[80:84], "little")
    if 84 + 50 * n == len(data):
        if n > MAX_VERTICES:
            raise TsvecInputError(
                f"{p}: STL has {n:,} triangles, more than the {MAX_VERTICES:,} accepted"
            )
        return  # a consistent binary STL
    if data.lstrip()[:5].lower() == b"solid" and b"facet" in data[:4096].lower():
        return  # ASCII STL (no declared counts)
    raise TsvecInputError(
        f"{p}: truncated or corrupt binary STL: its header declares {n:,} triangles "
        f"({84 + 50 * n:,} bytes), the file has {len(data):,}"
    )


_GLTF_COMPONENT_BYTES = {5120: 1, 5121: 1, 5122: 2, 5123: 2, 5125: 4, 5126: 4}
_GLTF_TYPE_SIZE = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}


def _precheck_glb(p: Path, data: bytes) -> None:
    """Binary glTF: header, JSON chunk, embedded buffers only, accessors inside their views."""
    import json
    import struct

    if len(data) < 20 or data[:4] != b"glTF":
        raise TsvecInputError(f"{p}: not a binary glTF (.glb) file (missing 'glTF' magic)")
    version, length = struct.unpack_from("<II", data, 4)
    if version != 2:
        raise TsvecInputError(f"{p}: glTF version {version} is not supported (only 2)")
    if length > len(data):
        raise TsvecInputError(
            f"{p}: truncated GLB: its header says {length:,} bytes, the file has {len(data):,}"
        )
    n_json, kind = struct.unpack_from("<II", data, 12)
    if kind != 0x4E4F534A or 20 + n_json > len(data):
        raise TsvecInputError(f"{p}: GLB has no valid JSON chunk")
    try:
        doc = json.loads(data[20 : 20 + n_json].decode("utf-8"))
    except (UnicodeDecodeError, ValueError):
        raise TsvecInputError(f"{p}: GLB's JSON chunk is not valid JSON") from None
    if not isinstance(doc, dict):
        raise TsvecInputError(f"{p}: GLB's JSON chunk is not an object")
    bin_len = 0
    off = 20 + ((n_json + 3) & ~3)
    if off + 8 <= len(data):
        bin_len = struct.unpack_from("<I", data, off)[0]
    buffers = doc.get("buffers") or []
    views = doc.get("bufferViews") or []
    try:
        for i, b in enumerate(buffers):
            if isinstance(b, dict) and b.get("uri") is not None:
                uri = str(b.get("uri"))
                what = "a data URI" if uri.startswith("data:") else f"the file {Path(uri).name!r}"
                raise TsvecInputError(
                    f"{p}: GLB buffer {i} refers to {what}; only buffers embedded in the .glb are "
                    "read (export as a single binary glTF)"
                )
        for i, a in enumerate(doc.get("accessors") or []):
            count = int(a.get("count", 0))
            per = _GLTF_COMPONENT_BYTES.get(int(a.get("componentType", 5126)), 4)
            per *= _GLTF_TYPE_SIZE.get(str(a.get("type", "SCALAR")), 1)
            if count < 0 or count > MAX_VERTICES:
                raise TsvecInputError(
                    f"{p}: GLB accessor {i} declares {count:,} elements, more than the "
                    f"{MAX_VERTICES:,} accepted"
                )
            if "bufferView" not in a:
                continue
            v = views[int(a["bufferView"])]
            avail = int(v.get("byteLength", 0)) - int(a.get("byteOffset", 0))
            stride = int(v.get("byteStride", 0) or per)
            need = 0 if count == 0 else (count - 1) * stride + per
            end = int(v.get("byteOffset", 0)) + int(v.get("byteLength", 0))
            if need > avail or end > bin_len:
                raise TsvecInputError(
                    f"{p}: corrupt GLB: accessor {i} declares {count:,} elements "
                    f"({need:,} bytes) but its buffer holds {max(0, min(avail, bin_len)):,}"
                )
    except TsvecInputError:
        raise
    except (AttributeError, IndexError, KeyError, TypeError, ValueError):
        raise TsvecInputError(f"{p}: GLB's accessors or buffer views are malformed") from None


def _read_ply_header(p: Path) -> tuple[_PlyHeader, bytes]:
    data = p.read_bytes()
    if len(data) == 0:
        raise TsvecInputError(f"{p}: file is empty")
    return _parse_ply_header(p, data), data


def _skip_binary_list_element(p: Path, e: _PlyElement, data: bytes, pos: int, endian: str) -> int:
    """Walk over an element with list properties (rare before 'vertex'); returns the new offset."""
    for _ in range(e.count):
        for _, t in e.props:
            if isinstance(t, tuple):
                cdt, idt = (np.dtype(endian + t[0]), np.dtype(endian + t[1]))
                if pos + cdt.itemsize > len(data):
                    raise TsvecInputError(f"{p}: truncated PLY (element '{e.name}')")
                n = int(np.frombuffer(data, cdt, 1, pos)[0])
                pos += cdt.itemsize + n * idt.itemsize
            else:
                pos += np.dtype(t).itemsize
    if pos > len(data):
        raise TsvecInputError(f"{p}: truncated PLY (element '{e.name}')")
    return pos


def _read_ply_vertices(p: Path) -> tuple[np.ndarray, _PlyHeader]:
    """Read the 'vertex' element of a PLY as a structured array (fields = property names)."""
    header, data = _read_ply_header(p)
    vert = header.element("vertex")
    if vert is None:
        raise TsvecInputError(f"{p}: PLY has no 'vertex' element")
    if vert.has_list:
        raise TsvecInputError(f"{p}: PLY 'vertex' element has list properties (unsupported)")
    names = [n for n, _ in vert.props]
    for axis in ("x", "y", "z"):
        if axis not in names:
            raise TsvecInputError(f"{p}: PLY vertices have no '{axis}' property")
    if header.fmt == "ascii":
        lines = data[header.body_offset :].decode("ascii", errors="replace").splitlines()
        lines = [ln for ln in lines if ln.strip()]
        start = 0
        for e in header.elements:
            if e is vert:
                break
            start += e.count
        rows = lines[start : start + vert.count]
        if len(rows) < vert.count:
            raise TsvecInputError(
                f"{p}: truncated PLY: {len(rows)} of {vert.count} vertex lines present"
            )
        try:
            table = np.array([r.split()[: len(names)] for r in rows], dtype=np.float64)
        except ValueError as exc:
            raise TsvecInputError(f"{p}: unparsable ASCII PLY vertex line") from exc
        if table.ndim != 2 or table.shape[1] != len(names):
            if vert.count > 0:
                raise TsvecInputError(f"{p}: ASCII PLY vertex lines have too few values")
            table = np.zeros((0, len(names)))
        out = np.zeros(vert.count, dtype=[(n, np.dtype(t)) for n, t in vert.props])
        for j, n in enumerate(names):
            out[n] = table[:, j]
        return out, header
    endian = "<" if header.fmt == "binary_little_endian" else ">"
    pos = header.body_offset
    for e in header.elements:
        if e is vert:
            break
        if e.has_list:
            pos = _skip_binary_list_element(p, e, data, pos, endian)
        else:
            pos += e.count * np.dtype([(n, endian + t) for n, t in e.props]).itemsize
    dtype = np.dtype([(n, endian + t) for n, t in vert.props])
    need = pos + vert.count * dtype.itemsize
    if need > len(data):
        raise TsvecInputError(
            f"{p}: truncated PLY: vertex data needs {need} bytes, file has {len(data)}"
        )
    return np.frombuffer(data, dtype, vert.count, pos), header


def load_colored_ply(path: str | os.PathLike) -> ColoredCloud:
    """Load an ROI-coloured point cloud (the benchmark format).

    Args:
        path: a PLY with vertex properties ``x,y,z[,nx,ny,nz][,red,green,blue[,alpha]]``.
            Faces, if any, are ignored.

    Returns:
        :class:`ColoredCloud` with ``roi = green / 255`` (zeros if the file has no colour).

    Raises:
        TsvecInputError: missing/empty/garbage/truncated file, no vertices, non-finite values.
    """
    p = _check_file(path)
    if p.suffix.lower() != ".ply":
        raise TsvecInputError(f"{p}: a coloured point cloud must be a .ply file")
    v, _ = _read_ply_vertices(p)
    if len(v) == 0:
        raise TsvecInputError(f"{p}: PLY has no vertices")
    names = v.dtype.names or ()
    points = np.stack([v["x"], v["y"], v["z"]], axis=1).astype(np.float64)
    if not np.all(np.isfinite(points)):
        raise TsvecInputError(f"{p}: vertex coordinates contain NaN or inf")
    normals = None
    if all(n in names for n in ("nx", "ny", "nz")):
        normals = np.stack([v["nx"], v["ny"], v["nz"]], axis=1).astype(np.float64)
        if not np.all(np.isfinite(normals)):
            raise TsvecInputError(f"{p}: vertex normals contain NaN or inf")
    if "green" in names:
        g = v["green"]
        if g.dtype.kind == "f":
            # Float colours are conventionally in [0, 1].
            roi = np.clip(g.astype(np.float64), 0.0, 1.0)
        else:
            roi = np.clip(g.astype(np.float64) / 255.0, 0.0, 1.0)
    else:
        roi = np.zeros(len(points))
    return ColoredCloud(points=points, normals=normals, roi=roi)


def save_colored_ply(
    path: str | os.PathLike,
    points: np.ndarray,
    normals: np.ndarray | None,
    roi: np.ndarray,
) -> None:
    """Write a coloured cloud in the benchmark format (binary little endian).

    Vertex layout: ``double x,y,z`` (so points round-trip exactly), ``float nx,ny,nz`` (if
    normals are given), ``uchar red,green,blue,alpha`` with ``green = round(255*roi)``,
    ``red = blue = 0``, ``alpha = 255``. The ROI round-trips to within 1/510.

    Args:
        path: output ``.ply`` path.
        points: (P, 3).
        normals: (P, 3) or None.
        roi: (P,) in [0, 1] (clipped).
    """
    p = Path(path)
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise TsvecInputError(f"save_colored_ply({p}): points must be (P, 3), got {pts.shape}")
    P = len(pts)
    r = np.asarray(roi, dtype=np.float64).reshape(-1)
    if r.shape != (P,):
        raise TsvecInputError(f"save_colored_ply({p}): roi must be ({P},), got {r.shape}")
    fields: list[tuple[str, str]] = [("x", "<f8"), ("y", "<f8"), ("z", "<f8")]
    if normals is not None:
        nrm = np.asarray(normals, dtype=np.float64)
        if nrm.shape != (P, 3):
            raise TsvecInputError(f"save_colored_ply({p}): normals must be ({P}, 3)")
        fields += [("nx", "<f4"), ("ny", "<f4"), ("nz", "<f4")]
    fields += [("red", "u1"), ("green", "u1"), ("blue", "u1"), ("alpha", "u1")]
    out = np.zeros(P, dtype=fields)
    out["x"], out["y"], out["z"] = pts[:, 0], pts[:, 1], pts[:, 2]
    if normals is not None:
        out["nx"], out["ny"], out["nz"] = nrm[:, 0], nrm[:, 1], nrm[:, 2]
    out["green"] = np.round(255.0 * np.clip(np.nan_to_num(r), 0.0, 1.0)).astype(np.uint8)
    out["alpha"] = 255
    type_name = {"<f8": "double", "<f4": "float", "u1": "uchar"}
    header = ["ply", "format binary_little_endian 1.0", "comment written by tsvec"]
    header.append(f"element vertex {P}")
    header += [f"property {type_name[t]} {n}" for n, t in fields]
    header.append("end_header")
    p.parent.mkdir(parents=True, exist_ok=True)
    with open(p, "wb") as f:
        f.write(("\n".join(header) + "\n").encode("ascii"))
        f.write(out.tobytes())


# ----------------------------------------------------------------------------------------------
# Meshes
# ----------------------------------------------------------------------------------------------


def load_mesh(path: str | os.PathLike) -> trimesh.Trimesh:
    """Load and clean a triangle mesh (OBJ, PLY with faces, STL, OFF, GLB).

    Multi-part files (e.g. GLB scenes) are concatenated (``force="mesh"``). Duplicate vertices
    are merged; degenerate and duplicate faces and unreferenced vertices are dropped.

    Raises:
        TsvecInputError: missing file, unsupported extension, unparsable or empty file, no
            faces, NaN/inf vertices, or nothing left after cleaning.
    """
    p = _check_file(path)
    ext = p.suffix.lower()
    if ext not in MESH_EXTENSIONS:
        raise TsvecInputError(
            f"{p}: unsupported mesh extension '{ext}' "
            f"(expected one of {', '.join(MESH_EXTENSIONS)})"
        )
    if p.stat().st_size == 0:
        raise TsvecInputError(f"{p}: file is empty")
    _precheck_mesh_file(p, ext)
    if ext == ".ply":
        # Check the header ourselves first: trimesh reports truncated/garbage PLYs unevenly.
        header, _ = _read_ply_header(p)
        face = header.element("face")
        if face is None or face.count == 0:
            raise TsvecInputError(f"{p}: PLY has no faces (it is a point cloud, not a mesh)")
    try:
        loaded = trimesh.load(str(p), force="mesh", process=False)
    except TsvecInputError:
        raise
    except Exception as exc:  # trimesh raises many types for bad files
        raise TsvecInputError(f"{p}: cannot parse mesh ({type(exc).__name__}: {exc})") from exc
    if not isinstance(loaded, trimesh.Trimesh):
        raise TsvecInputError(f"{p}: file holds no triangle mesh (got {type(loaded).__name__})")
    vertices = np.asarray(loaded.vertices, dtype=np.float64)
    faces = np.asarray(loaded.faces, dtype=np.int64)
    if len(vertices) == 0:
        raise TsvecInputError(f"{p}: mesh has no vertices")
    if faces.ndim != 2 or len(faces) == 0:
        raise TsvecInputError(f"{p}: mesh has no faces")
    if not np.all(np.isfinite(vertices)):
        raise TsvecInputError(f"{p}: mesh vertices contain NaN or inf")
    if faces.min() < 0 or faces.max() >= len(vertices):
        raise TsvecInputError(f"{p}: face indices out of range")
    mesh = trimesh.Trimesh(vertices=vertices, faces=faces, process=True)
    keep = mesh.nondegenerate_faces() & mesh.unique_faces()
    mesh.update_faces(keep)
    mesh.remove_unreferenced_vertices()
    if len(mesh.faces) == 0:
        raise TsvecInputError(f"{p}: no valid faces left after dropping degenerate/duplicate ones")
    return mesh


def precheck_upload(path: str | os.PathLike) -> None:
    """The header-level checks of :func:`load_any` alone (declared counts, sizes), without
    parsing the body: the studio runs them before handing a file to a child parser."""
    p = _check_file(path)
    ext = p.suffix.lower()
    if ext not in MESH_EXTENSIONS:
        raise TsvecInputError(f"{p}: unsupported extension '{ext}'")
    if p.stat().st_size == 0:
        raise TsvecInputError(f"{p}: file is empty")
    if ext == ".ply":
        _read_ply_header(p)
    else:
        _precheck_mesh_file(p, ext)


def check_declared_counts(path: str | os.PathLike, what: str) -> None:
    """Text formats that declare their sizes (OFF, ASCII PLY) must hold that many data lines:
    trimesh silently keeps the part of a truncated file that is there. ``what`` names the file
    in the message (the caller's name for it, never a server path)."""
    path = Path(path)
    ext = path.suffix.lower()
    if ext not in (".off", ".ply"):
        return
    data = path.read_bytes()
    need = None
    if ext == ".ply":
        header = _parse_ply_header(path, data)
        if header.fmt != "ascii":
            return
        body = data[header.body_offset :].decode("ascii", errors="replace").splitlines()
        need = sum(e.count for e in header.elements)
    else:
        lines = [
            ln.split("#", 1)[0].strip()
            for ln in data.decode("ascii", errors="replace").splitlines()
        ]
        lines = [ln for ln in lines if ln]
        if not lines or not lines[0].upper().endswith("OFF"):
            return
        head = lines[0][:-3].split() if len(lines[0]) > 3 else []
        rest = lines[1:]
        if not head and rest:
            head, rest = rest[0].split(), rest[1:]
        try:
            need = int(head[0]) + int(head[1])
        except (IndexError, ValueError):
            return
        body = rest
    have = sum(1 for ln in body if ln.strip())
    if need is not None and have < need:
        raise TsvecInputError(
            f"{what}: truncated file: its header declares {need} data lines, {have} are present"
        )


def load_any(
    path: str | os.PathLike,
) -> tuple[trimesh.Trimesh | None, ColoredCloud | None]:
    """Load a file as a mesh or as a coloured cloud, whichever it is.

    A ``.ply`` with no faces is a cloud (returned as ``(None, cloud)``); any other supported
    file is a mesh (``(mesh, None)``).
    """
    p = _check_file(path)
    if p.suffix.lower() == ".ply":
        header, _ = _read_ply_header(p)
        face = header.element("face")
        if face is None or face.count == 0:
            return None, load_colored_ply(p)
    return load_mesh(p), None
