"""Point-cloud files: PLY (binary little-endian written, ASCII/binary read), CSV and VTK PolyData (``.vtp``).

Every writer writes to a temporary file in the target's folder and renames it over the target when
complete (:func:`dapuzzo_nb.fileio.atomic_write`): a kill or a full disk never leaves a half-written file,
and the previous file stays intact until the rename.

PLY vertex properties written (all per point): ``x y z`` (double, mm), ``sigma`` (double, Helmert
point error, mm), ``cov_xx cov_xy cov_xz cov_yy cov_yz cov_zz`` (double, mm²), ``red green blue``
(uchar; a grey cloud writes grey three times), ``u_<j> v_<j>`` (double, px, camera j) and every
diagnostic (double, int or uchar). A ``comment dapuzzo_nb {json}`` header line keeps the camera
names, the original diagnostic names and whether the colour is grey, so that a round trip returns
the same :class:`PointCloud`. PLY files of other tools need only ``x y z``; unknown properties
become diagnostics.

VTP (VTK XML PolyData, read by PyVista, ParaView and every VTK reader with all per-point arrays; VTK's
PLY reader keeps only coordinates, normals and colours): one vertex per point and the point arrays ``sigma``,
``cov_xx … cov_zz``, ``RGB`` (uchar, 3 components) or ``grey``, ``u_<j> v_<j>`` and the diagnostics, with
the same ``dapuzzo_nb`` JSON (camera names, diagnostic names) as a field-data string.

CSV header: ``x_mm,y_mm,z_mm,sigma_mm,cov_xx,…,grey|red,green,blue,u_<camera>,v_<camera>,…,<diagnostics>``
(:meth:`PointCloud.to_dataframe`); reading also accepts plain ``x,y,z`` (any case) or headerless
numeric files (first three columns), comma, semicolon or whitespace separated.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np

from dapuzzo_nb.errors import InputError
from dapuzzo_nb.fileio import atomic_write

from .cloud import COV_NAMES, PointCloud, cov_from_columns, cov_to_columns

__all__ = [
    "write_point_cloud",
    "read_point_cloud",
    "write_ply",
    "read_ply",
    "write_csv",
    "read_csv",
    "write_vtp",
    "read_vtp",
    "cloud_columns",
]

_PLY_TYPES = {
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
_META_TAG = "dapuzzo_nb"


def _suffix(path: Path) -> str:
    s = path.suffix.lower()
    if s not in (".ply", ".csv", ".txt", ".xyz", ".vtp"):
        raise InputError(f"{path}: unknown point-cloud format {s!r} (use .ply, .csv or .vtp)")
    return s


def write_point_cloud(path, cloud: PointCloud, *, binary: bool = True) -> Path:
    """Write ``cloud`` as PLY (``.ply``; binary little-endian unless ``binary=False``), CSV (``.csv``) or VTK
    PolyData (``.vtp``), atomically (see the module docstring)."""
    path = Path(path)
    s = _suffix(path)
    if s == ".ply":
        return write_ply(path, cloud, binary=binary)
    if s == ".vtp":
        return write_vtp(path, cloud)
    return write_csv(path, cloud)


def read_point_cloud(path) -> PointCloud:
    """Read a PLY (ASCII or binary), CSV (ours or another tool's plain x, y, z) or VTP point cloud."""
    path = Path(path)
    s = _suffix(path)
    if s == ".ply":
        return read_ply(path)
    if s == ".vtp":
        return read_vtp(path)
    return read_csv(path)


# --- PLY ---------------------------------------------------------------------------------------
def _prop_name(name: str) -> str:
    clean = re.sub(r"[^A-Za-z0-9_]", "_", name)
    return clean if clean and not clean[0].isdigit() else "d_" + clean


def _diag_dtype(a: np.ndarray) -> tuple[str, str]:
    if a.dtype == bool:
        return "uchar", "u1"
    if np.issubdtype(a.dtype, np.integer) and (a.size == 0 or (a.min() >= -(2**31) and a.max() < 2**31)):
        return "int", "i4"
    if np.issubdtype(a.dtype, np.number):
        return "double", "f8"
    raise InputError(f"diagnostic of dtype {a.dtype} cannot be written to PLY (numeric arrays only)")


def cloud_columns(cloud: PointCloud) -> tuple[list[tuple[str, str, str, np.ndarray]], dict]:
    """The per-point columns of a cloud as written to PLY and VTP: [(name, PLY type, numpy type, data)] and the
    ``dapuzzo_nb`` metadata (camera names, original diagnostic names, grey colour)."""
    fields: list[tuple[str, str, str, np.ndarray]] = []  # (ply name, ply type, numpy type, data)
    for k, name in enumerate("xyz"):
        fields.append((name, "double", "f8", cloud.xyz[:, k]))
    if cloud.sigma is not None:
        fields.append(("sigma", "double", "f8", cloud.sigma))
    if cloud.cov is not None:
        for name, col in zip(COV_NAMES, cov_to_columns(cloud.cov).T):
            fields.append((name, "double", "f8", col))
    meta: dict = {"cameras": list(cloud.camera_names), "diagnostics": {}, "grey": False}
    if cloud.colour is not None:
        rgb = np.repeat(cloud.colour[:, None], 3, axis=1) if cloud.colour.ndim == 1 else cloud.colour
        meta["grey"] = cloud.colour.ndim == 1
        for k, name in enumerate(("red", "green", "blue")):
            fields.append((name, "uchar", "u1", rgb[:, k]))
    if cloud.image_points is not None:
        for j in range(len(cloud.camera_names)):
            fields.append((f"u_{j}", "double", "f8", cloud.image_points[:, j, 0]))
            fields.append((f"v_{j}", "double", "f8", cloud.image_points[:, j, 1]))
    taken = {f[0] for f in fields}
    for key, val in cloud.diagnostics.items():
        pname = _prop_name(key)
        while pname in taken:
            pname += "_"
        taken.add(pname)
        ptype, ntype = _diag_dtype(val)
        meta["diagnostics"][pname] = {"name": key, "bool": bool(val.dtype == bool)}
        fields.append((pname, ptype, ntype, val))
    return fields, meta


def write_ply(path, cloud: PointCloud, *, binary: bool = True) -> Path:
    """PLY writer (numpy structured array, no extra dependency); see the module docstring for the properties."""
    path = Path(path)
    n = len(cloud)
    fields, meta = cloud_columns(cloud)
    fmt = "binary_little_endian" if binary else "ascii"
    header = [
        "ply",
        f"format {fmt} 1.0",
        f"comment {_META_TAG} {json.dumps(meta, ensure_ascii=True)}",
        f"element vertex {n}",
    ]
    header += [f"property {t} {name}" for name, t, _, _ in fields]
    header.append("end_header")
    arr = np.empty(n, dtype=[(name, "<" + nt) for name, _, nt, _ in fields])
    for name, _, _, data in fields:
        arr[name] = data
    with atomic_write(path, "wb") as f:
        f.write(("\n".join(header) + "\n").encode("ascii"))
        if binary:
            f.write(arr.tobytes())
        else:
            fmts = ["%d" if nt[0] in "iu" else "%.17g" for _, _, nt, _ in fields]
            np.savetxt(f, arr, fmt=fmts, delimiter=" ")
    return path


def _parse_ply_header(path: Path, raw: bytes):
    end = raw.find(b"end_header")
    if not raw.startswith(b"ply") or end < 0:
        raise InputError(f"{path}: not a PLY file (no 'ply' magic or 'end_header')")
    nl = raw.find(b"\n", end)
    body_start = nl + 1 if nl >= 0 else len(raw)
    lines = raw[:end].decode("ascii", errors="replace").splitlines()
    fmt, meta, elements = None, {}, []
    for line in lines[1:]:
        tok = line.split()
        if not tok:
            continue
        if tok[0] == "format":
            fmt = tok[1]
        elif tok[0] == "comment" and len(tok) > 2 and tok[1] == _META_TAG:
            try:
                meta = json.loads(line.split(_META_TAG, 1)[1])
            except json.JSONDecodeError as e:
                raise InputError(f"{path}: corrupt dapuzzo_nb header comment: {e}") from None
        elif tok[0] == "element":
            elements.append({"name": tok[1], "count": int(tok[2]), "props": []})
        elif tok[0] == "property":
            if not elements:
                raise InputError(f"{path}: property before any element")
            if tok[1] == "list":
                elements[-1]["props"].append((tok[4], "list", tok[2], tok[3]))
            else:
                if tok[1] not in _PLY_TYPES:
                    raise InputError(f"{path}: unknown PLY property type {tok[1]!r}")
                elements[-1]["props"].append((tok[2], tok[1]))
    if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
        raise InputError(f"{path}: unsupported PLY format {fmt!r}")
    return fmt, meta, elements, body_start


def read_ply(path) -> PointCloud:
    """Read the vertex element of a PLY file (ASCII, binary little- or big-endian) as a :class:`PointCloud`."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: point-cloud file not found")
    raw = path.read_bytes()
    fmt, meta, elements, pos = _parse_ply_header(path, raw)
    names = [e["name"] for e in elements]
    if "vertex" not in names:
        raise InputError(f"{path}: PLY file has no vertex element")
    vi = names.index("vertex")
    vert = elements[vi]
    if any(len(p) != 2 for p in vert["props"]):
        raise InputError(f"{path}: list properties in the vertex element are not supported")
    n = vert["count"]
    if fmt == "ascii":
        lines = raw[pos:].decode("ascii", errors="replace").splitlines()
        skip = sum(e["count"] for e in elements[:vi])
        rows = lines[skip : skip + n]
        if len(rows) < n:
            raise InputError(f"{path}: truncated PLY file ({len(rows)} of {n} vertices)")
        width = len(vert["props"])
        try:
            table = np.array([r.split()[:width] for r in rows], dtype=np.float64).reshape(n, width)
        except ValueError:
            raise InputError(f"{path}: corrupt ASCII PLY vertex data") from None
        data = {p[0]: table[:, k].astype(_PLY_TYPES[p[1]]) for k, p in enumerate(vert["props"])}
    else:
        end = "<" if fmt == "binary_little_endian" else ">"
        for e in elements[:vi]:
            if any(len(p) != 2 for p in e["props"]):
                raise InputError(f"{path}: element {e['name']!r} with list properties precedes the vertices")
            pos += e["count"] * int(np.dtype([(p[0], end + _PLY_TYPES[p[1]]) for p in e["props"]]).itemsize)
        dt = np.dtype([(p[0], end + _PLY_TYPES[p[1]]) for p in vert["props"]])
        if len(raw) < pos + n * dt.itemsize:
            raise InputError(f"{path}: truncated PLY file (vertex data shorter than {n} vertices)")
        arr = np.frombuffer(raw, dtype=dt, count=n, offset=pos)
        data = {name: arr[name].astype(arr[name].dtype.newbyteorder("=")) for name in dt.names}
    return _cloud_from_columns(path, data, meta)


def _cloud_from_columns(path: Path, data: dict, meta: dict) -> PointCloud:
    data = dict(data)
    lower = {k.lower(): k for k in data}

    def pop(*cands):
        for c in cands:
            if c in data:
                return data.pop(c)
            if c.lower() in lower and lower[c.lower()] in data:
                return data.pop(lower[c.lower()])
        return None

    x, y, z = pop("x_mm", "x"), pop("y_mm", "y"), pop("z_mm", "z")
    if x is None or y is None or z is None:
        raise InputError(f"{path}: no x, y, z coordinates found (columns: {', '.join(map(str, data)) or 'none'})")
    xyz = np.column_stack([x, y, z]).astype(np.float64)
    sigma = pop("sigma_mm", "sigma")
    cov = None
    if all(c in data for c in COV_NAMES):
        cov = cov_from_columns(np.column_stack([data.pop(c) for c in COV_NAMES]))
    colour = None
    grey = pop("grey", "gray")
    if grey is not None:
        colour = grey
    else:
        rgb = [pop(c, "diffuse_" + c) for c in ("red", "green", "blue")]
        if all(c is not None for c in rgb):
            colour = np.column_stack(rgb)
            if meta.get("grey"):
                colour = colour[:, 0]
    image_points, cams = None, ()
    meta_cams = meta.get("cameras", [])
    if meta_cams and all(f"u_{j}" in data and f"v_{j}" in data for j in range(len(meta_cams))):
        cams = tuple(meta_cams)
        image_points = np.stack(
            [np.column_stack([data.pop(f"u_{j}"), data.pop(f"v_{j}")]) for j in range(len(cams))], 1
        )
    else:
        found = [k[2:] for k in data if k.startswith("u_") and "v_" + k[2:] in data]
        if found:
            cams = tuple(found)
            image_points = np.stack([np.column_stack([data.pop("u_" + c), data.pop("v_" + c)]) for c in cams], 1)
    diag_meta = meta.get("diagnostics", {})
    diagnostics = {}
    for key, val in data.items():
        info = diag_meta.get(key)
        if info is not None:
            diagnostics[info["name"]] = val.astype(bool) if info.get("bool") else val
        else:
            diagnostics[str(key)] = np.asarray(val)
    if colour is not None:
        colour = np.asarray(colour)
        if np.issubdtype(colour.dtype, np.floating) and colour.size and np.nanmax(colour) <= 1.0:
            colour = colour * 255.0  # some tools write colours as floats in [0, 1]
    try:
        return PointCloud(
            xyz=xyz,
            sigma=sigma,
            cov=cov,
            colour=colour,
            image_points=image_points,
            camera_names=cams,
            diagnostics=diagnostics,
        )
    except InputError as e:
        raise InputError(f"{path}: {e}") from None


# --- CSV ---------------------------------------------------------------------------------------
def write_csv(path, cloud: PointCloud) -> Path:
    """CSV with the columns of :meth:`PointCloud.to_dataframe` (floats written round-trip exact)."""
    path = Path(path)
    df = cloud.to_dataframe()
    with atomic_write(path, "w") as f:
        df.to_csv(f, index=False, lineterminator="\n")
    return path


def _sniff_sep(first_line: str) -> str:
    if "," in first_line:
        return ","
    if ";" in first_line:
        return ";"
    return r"\s+"


def read_csv(path) -> PointCloud:
    """CSV point cloud: our columns, plain ``x,y,z`` of other tools, or headerless numeric columns."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: point-cloud file not found")
    with open(path, encoding="utf-8", errors="replace") as f:
        first = f.readline()
        while first.startswith("#"):
            first = f.readline()
    if not first.strip():
        raise InputError(f"{path}: empty point-cloud file")
    sep = _sniff_sep(first)
    tokens = [t for t in re.split(sep, first.strip()) if t]
    try:
        [float(t) for t in tokens]
        headerless = True
    except ValueError:
        headerless = False
    import pandas as pd  # only for CSV clouds: measuring and the binary formats never import it

    try:
        df = pd.read_csv(
            path, sep=sep, comment="#", header=None if headerless else 0, engine="c" if sep != r"\s+" else "python"
        )
    except (pd.errors.ParserError, UnicodeDecodeError) as e:
        raise InputError(f"{path}: corrupt CSV point cloud: {e}") from None
    if len(df) == 0:
        df = df.astype(np.float64)  # a header-only file: an empty cloud
    if headerless:
        if df.shape[1] < 3:
            raise InputError(f"{path}: headerless point file needs at least 3 columns (x y z)")
        df.columns = ["x", "y", "z"] + [f"col{j}" for j in range(3, df.shape[1])]
    data = {str(c).strip(): df[c].to_numpy() for c in df.columns}
    for key in ("x_mm", "y_mm", "z_mm", "x", "y", "z", "X", "Y", "Z"):
        if key in data and not np.issubdtype(data[key].dtype, np.number):
            raise InputError(f"{path}: column {key!r} is not numeric")
    return _cloud_from_columns(path, data, {})


# --- VTP (VTK XML PolyData) ------------------------------------------------------------------------
_VTK_TYPES = {"f8": "Float64", "u1": "UInt8", "i4": "Int32", "i8": "Int64"}


def write_vtp(path, cloud: PointCloud) -> Path:
    """VTK XML PolyData with one vertex per point and every per-point array (see the module docstring).

    Written by numpy, not VTK: uncompressed little-endian binary in the appended section (``encoding="raw"``,
    UInt64 block headers), as ParaView and VTK read it. VTK's own writer needs pyvista and VTK imported (~0.4 s)
    and base64 + LZ4 (0.26 s) for a 147 k-point cloud, and its file was no smaller (39.4 MB against 38 MB raw
    data: base64 takes back what LZ4 gains on doubles).
    """
    path = Path(path)
    fields, meta = cloud_columns(cloud)
    n = len(cloud)
    by_name = {f[0]: f for f in fields}
    rgb = [by_name.pop(c, None) for c in ("red", "green", "blue")]
    for name in "xyz":
        by_name.pop(name)
    point_arrays = []  # (name, VTK type, components, little-endian bytes)
    if cloud.colour is not None:
        if meta["grey"]:
            point_arrays.append(("grey", "UInt8", 1, np.asarray(rgb[0][3], np.uint8)))
        else:
            point_arrays.append(("RGB", "UInt8", 3, np.column_stack([np.asarray(c[3], np.uint8) for c in rgb])))
    for name, _, ntype, data in by_name.values():
        point_arrays.append((name, _VTK_TYPES[ntype], 1, np.asarray(data, dtype="<" + ntype)))
    blocks: list[np.ndarray] = []

    def appended(a: np.ndarray) -> int:
        offset = sum(8 + b.nbytes for b in blocks)
        blocks.append(np.ascontiguousarray(a))
        return offset

    def data_array(name, vtype, ncomp, a) -> str:
        comp = f' NumberOfComponents="{ncomp}"' if ncomp > 1 else ""
        nm = f' Name="{_xml_attr(name)}"' if name else ""
        return f'<DataArray type="{vtype}"{nm}{comp} format="appended" offset="{appended(a)}"/>'

    lines = [
        '<?xml version="1.0"?>',
        '<VTKFile type="PolyData" version="1.0" byte_order="LittleEndian" header_type="UInt64">',
        "<PolyData>",
        "<FieldData>",
        # a string array in ASCII is the character codes, each string ended by a 0
        f'<Array type="String" Name="{_META_TAG}" NumberOfTuples="1" format="ascii">',
        " ".join(str(c) for c in json.dumps(meta, ensure_ascii=True).encode("ascii")) + " 0",
        "</Array>",
        "</FieldData>",
        f'<Piece NumberOfPoints="{n}" NumberOfVerts="{n}" NumberOfLines="0" NumberOfStrips="0" NumberOfPolys="0">',
        "<PointData>",
        *(data_array(*a) for a in point_arrays),
        "</PointData>",
        "<Points>",
        data_array("Points", "Float64", 3, np.asarray(cloud.xyz, dtype="<f8")),
        "</Points>",
        "<Verts>",
        data_array("connectivity", "Int64", 1, np.arange(n, dtype="<i8")),
        data_array("offsets", "Int64", 1, np.arange(1, n + 1, dtype="<i8")),
        "</Verts>",
        "</Piece>",
        "</PolyData>",
        '<AppendedData encoding="raw">',
    ]
    with atomic_write(path, "wb") as f:
        f.write(("\n".join(lines) + "\n_").encode("ascii"))
        for b in blocks:
            f.write(np.uint64(b.nbytes).astype("<u8").tobytes())
            f.write(memoryview(b).cast("B"))
        f.write(b"\n</AppendedData>\n</VTKFile>\n")
    return path


def _xml_attr(s: str) -> str:
    return str(s).replace("&", "&amp;").replace('"', "&quot;").replace("<", "&lt;").replace(">", "&gt;")


def read_vtp(path) -> PointCloud:
    """Read a VTK XML PolyData file (ours with every array, or another tool's: points + any point arrays)."""
    import pyvista as pv
    from vtkmodules.vtkIOXML import vtkXMLPolyDataReader

    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: point-cloud file not found")
    raw = path.read_bytes()
    if b"<VTKFile" not in raw[:512] or b'type="PolyData"' not in raw[:512]:
        raise InputError(f"{path}: not a VTK XML PolyData file")
    r = vtkXMLPolyDataReader()
    r.ReadFromInputStringOn()
    r.SetInputString(raw)
    r.Update()
    poly = pv.wrap(r.GetOutput())
    if poly.n_points == 0 and b'NumberOfPoints="0"' not in raw:
        raise InputError(f"{path}: corrupt or truncated VTK PolyData file")
    meta = {}
    if _META_TAG in poly.field_data:
        try:
            meta = json.loads(str(np.asarray(poly.field_data[_META_TAG]).ravel()[0]))
        except (json.JSONDecodeError, IndexError) as e:
            raise InputError(f"{path}: corrupt dapuzzo_nb field data: {e}") from None
    xyz = np.asarray(poly.points, dtype=np.float64).reshape(-1, 3)
    data = {"x": xyz[:, 0], "y": xyz[:, 1], "z": xyz[:, 2]}
    for name in poly.point_data.keys():
        a = np.asarray(poly.point_data[name])
        if a.ndim == 2 and a.shape[1] == 3 and name.upper() == "RGB":
            data.update({"red": a[:, 0], "green": a[:, 1], "blue": a[:, 2]})
        elif a.ndim == 1:
            data[name] = a
        else:
            for j in range(a.shape[1]):
                data[f"{name}_{j}"] = a[:, j]
    return _cloud_from_columns(path, data, meta)
