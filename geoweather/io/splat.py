"""3D Gaussian Splatting `.ply` files: the one reader and writer of the format.

Layouts read (recognised by the header, never by the file's suffix; antimatter15's headerless
`.splat` alone by its suffix):

* INRIA's standard layout (Kerbl et al. 2023, `GaussianModel.save_ply`), one `vertex` element,
  per Gaussian: `x y z`, optional `nx ny nz` (zeros), `f_dc_0..2` (SH degree-0 coefficients),
  `f_rest_0..` (3 ((d+1)^2 - 1) higher SH coefficients, channel-major: `f_rest_{c K + k}` is
  coefficient k+1 of channel c, K = (d+1)^2 - 1, d <= 3), `opacity` (a logit), `scale_0..2`
  (natural logs of the standard deviations), `rot_0..3` (a w x y z quaternion, any norm).
  Properties may be `float`, `double` or `half` (float16, as some exporters write them; plyfile
  does not know `half`, so the header and the data are parsed here with numpy).
* SuperSplat / PlayCanvas `compressed.ply`: a `chunk` element (per 256 Gaussians, the min and
  max of position, log-scale and optionally colour) and a `vertex` element of four packed
  uint32 (`packed_position` 11-10-11, `packed_rotation` 2+10+10+10 "smallest three",
  `packed_scale` 11-10-11, `packed_color` 8-8-8-8 colour and opacity), with an optional `sh`
  element of uint8 `f_rest_*` quantised to [-4, 4].
* antimatter15's `.splat` (the web viewer's format, also written by Polycam, Luma and
  SuperSplat): no header, 32 bytes a Gaussian, little endian, as antimatter15/splat's
  `convert.py` writes them: position 3 x float32, standard deviations 3 x float32 (exp'd
  log-scales), RGBA 4 x uint8 ((0.5 + SH_C0 f_dc) x 255 and sigmoid(opacity) x 255, clipped),
  rotation 4 x uint8 (w x y z of the unit quaternion, q x 128 + 128). SH degree 0 only. Having no
  header it is recognised by its suffix `.splat` (`is_antimatter_splat`); a size that is no
  multiple of 32 is refused by name.

`SplatData` holds the parameters exactly as the file stores them (logits, logs, raw quaternions),
so writing what was read reproduces it; activated values are properties.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..config import ConfigError
from .atomic import atomic_write_bytes
from .lfs import check_not_lfs_pointer

SH_C0 = 0.28209479177387814
"""Y_0^0 = 1 / (2 sqrt(pi)): f_dc is the degree-0 coefficient, colour = 0.5 + SH_C0 f_dc."""

_PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2", "int16": "i2",
    "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "half": "f2", "float16": "f2", "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}
_FORMATS = {"binary_little_endian": "<", "binary_big_endian": ">", "ascii": "ascii"}
_REQUIRED = ("x", "y", "z", "f_dc_0", "f_dc_1", "f_dc_2", "opacity",
             "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3")
_PACKED = ("packed_position", "packed_rotation", "packed_scale", "packed_color")
_CHUNK = 256
"""Gaussians per chunk of the compressed layout."""
_SH_RANGE = 4.0
"""The compressed layout stores f_rest as uint8 over [-4, 4]."""


# --- header ----------------------------------------------------------------------------------
@dataclass(frozen=True)
class PlyElement:
    name: str
    count: int
    properties: tuple[tuple[str, str], ...]
    """(name, ply type) of scalar properties; a list property has type 'list'."""

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(p for p, _ in self.properties)


@dataclass(frozen=True)
class PlyHeader:
    format: str  # "<", ">" or "ascii"
    elements: tuple[PlyElement, ...]
    data_offset: int

    def element(self, name: str) -> PlyElement | None:
        return next((e for e in self.elements if e.name == name), None)


def read_ply_layout(path: str | Path) -> PlyHeader:
    """Parse a PLY header with types and counts (`io.ply.read_ply_header` lists names only; a
    splat needs each property's type, `half` included, and each element's count to read the data)."""
    path = Path(path)
    try:
        with open(path, "rb") as f:
            head = f.read(1 << 16)
    except OSError as e:
        raise ConfigError(f"{path}: cannot read ({e.strerror})") from None
    if not head.startswith(b"ply"):
        check_not_lfs_pointer(path, "PLY file")
        raise ConfigError(f"{path}: not a PLY file (no 'ply' magic)")
    end = head.find(b"end_header")
    if end < 0:
        raise ConfigError(f"{path}: PLY header has no end_header")
    nl = head.find(b"\n", end)
    data_offset = nl + 1 if nl >= 0 else len(head)
    fmt, elements, cur = None, [], None
    for raw in head[:end].decode("ascii", "replace").splitlines()[1:]:
        tok = raw.split()
        if not tok or tok[0] in ("comment", "obj_info"):
            continue
        if tok[0] == "format":
            if len(tok) < 2 or tok[1] not in _FORMATS:
                raise ConfigError(f"{path}: unknown PLY format {' '.join(tok[1:])!r}")
            fmt = _FORMATS[tok[1]]
        elif tok[0] == "element":
            try:
                cur = [tok[1], int(tok[2]), []]
            except (IndexError, ValueError):
                raise ConfigError(f"{path}: bad PLY element line {raw.strip()!r}") from None
            elements.append(cur)
        elif tok[0] == "property":
            if cur is None or len(tok) < 3:
                raise ConfigError(f"{path}: bad PLY property line {raw.strip()!r}")
            if tok[1] == "list":
                cur[2].append((tok[-1], "list"))
            elif tok[1] in _PLY_TYPES:
                cur[2].append((tok[2], tok[1]))
            else:
                raise ConfigError(f"{path}: PLY property {tok[2]!r} has unknown type {tok[1]!r}")
    if fmt is None:
        raise ConfigError(f"{path}: PLY header has no format line")
    return PlyHeader(fmt, tuple(PlyElement(n, c, tuple(p)) for n, c, p in elements), data_offset)


def sniff_ply(path: str | Path) -> str:
    """What a .ply holds, from its header: "splat" (INRIA 3DGS), "splat-compressed"
    (SuperSplat/PlayCanvas), "mesh" (has faces) or "points" (vertices only)."""
    hdr = read_ply_layout(path)
    vertex = hdr.element("vertex")
    if hdr.element("chunk") is not None and vertex is not None and "packed_position" in vertex.names:
        return "splat-compressed"
    if vertex is not None and {"opacity", "scale_0", "rot_0"} <= set(vertex.names):
        return "splat"
    face = hdr.element("face")
    if face is not None and face.count > 0:
        return "mesh"
    return "points"


# --- data ------------------------------------------------------------------------------------
@dataclass(frozen=True)
class SplatData:
    """N Gaussians as a 3DGS file stores them (numpy float32).

    means: (N, 3) positions in the file's frame; sh: (N, (d+1)^2, 3) SH coefficients, [:, 0]
    is f_dc; opacity_logit: (N,); log_scales: (N, 3); quats: (N, 4) w x y z, raw (any nonzero
    norm); normals: (N, 3) or None (INRIA writes zeros).
    """

    means: np.ndarray
    sh: np.ndarray
    opacity_logit: np.ndarray
    log_scales: np.ndarray
    quats: np.ndarray
    normals: np.ndarray | None = None

    def __post_init__(self) -> None:
        n = len(self.means)
        k = self.sh.shape[1] if self.sh.ndim == 3 else -1
        if k not in (1, 4, 9, 16) or self.sh.shape != (n, k, 3):
            raise ConfigError(f"SplatData.sh: expected shape (N, 1|4|9|16, 3), got {self.sh.shape}")
        for name, shape in (("means", (n, 3)), ("opacity_logit", (n,)), ("log_scales", (n, 3)),
                            ("quats", (n, 4))):
            if getattr(self, name).shape != shape:
                raise ConfigError(f"SplatData.{name}: expected shape {shape}, got {getattr(self, name).shape}")

    def __len__(self) -> int:
        return len(self.means)

    @property
    def sh_degree(self) -> int:
        return int(round(np.sqrt(self.sh.shape[1]))) - 1

    @property
    def opacities(self) -> np.ndarray:
        """(N,) float32 sigmoid of the logit."""
        return (1.0 / (1.0 + np.exp(-self.opacity_logit.astype(np.float64)))).astype(np.float32)

    @property
    def scales(self) -> np.ndarray:
        """(N, 3) float32 standard deviations."""
        return np.exp(self.log_scales).astype(np.float32)

    @property
    def unit_quats(self) -> np.ndarray:
        """(N, 4) float32 normalised w x y z."""
        q = self.quats.astype(np.float64)
        return (q / np.linalg.norm(q, axis=1, keepdims=True)).astype(np.float32)


def read_splat(path: str | Path) -> SplatData:
    """Read a 3DGS .ply (either layout) or an antimatter15 .splat. Bad files raise one ConfigError line naming the file
    and the field: missing properties, NaN or infinite values, zero-norm quaternions, an SH
    count that is no degree, data shorter or longer than the header's count."""
    path = Path(path)
    if is_antimatter_splat(path):
        return read_antimatter_splat(path)
    hdr = read_ply_layout(path)
    kind = sniff_ply(path)
    if kind not in ("splat", "splat-compressed"):
        raise ConfigError(f"{path}: not a 3DGS splat (a {kind} PLY: its vertices lack opacity/scale_0/rot_0)")
    arrays = _read_elements(path, hdr)
    data = _from_standard(path, arrays["vertex"]) if kind == "splat" else _from_compressed(path, hdr, arrays)
    _validate(path, data)
    return data


ANTIMATTER_SUFFIX = ".splat"
_ANTIMATTER_DTYPE = np.dtype([("position", "<f4", 3), ("scale", "<f4", 3), ("rgba", "u1", 4), ("rot", "u1", 4)])
"""One Gaussian of antimatter15's .splat: 32 bytes."""
_CODE_HALF = 0.5
"""A uint8 colour or alpha code stands for the values within half a code of it: alpha 0 and 255
are read as 0.5 / 255 and 254.5 / 255 (a finite logit), a scale of 0 as a tenth of the file's
smallest positive one (a finite log)."""


def is_antimatter_splat(path: str | Path) -> bool:
    """Whether a file is to be read as an antimatter15 .splat: the suffix, and no PLY magic (the
    format has no header to test; `read_antimatter_splat` checks the size is whole Gaussians)."""
    p = Path(path)
    if p.suffix.lower() != ANTIMATTER_SUFFIX or not p.is_file():
        return False
    try:
        with open(p, "rb") as f:
            return f.read(3) != b"ply"
    except OSError:
        return True  # the reader names the error


def read_antimatter_splat(path: str | Path) -> SplatData:
    """Read an antimatter15 `.splat` (module docstring) into `SplatData`'s stored parameters: the
    inverse of `convert.py`'s activations, exact up to the uint8 quantisation of colour (1/255),
    opacity and rotation (1/128 a component)."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as e:
        raise ConfigError(f"{path}: cannot read ({e.strerror or e})") from None
    check_not_lfs_pointer(path, "splat", data=raw)
    size = _ANTIMATTER_DTYPE.itemsize
    if len(raw) == 0:
        raise ConfigError(f"{path}: an empty file (no Gaussians; antimatter15 .splat)")
    if len(raw) % size:
        raise ConfigError(f"{path}: {len(raw)} bytes is no whole number of {size}-byte Gaussians "
                          "(antimatter15 .splat: position, scale, RGBA, rotation)")
    v = np.frombuffer(raw, _ANTIMATTER_DTYPE)
    means = np.ascontiguousarray(v["position"], np.float32)
    scale = v["scale"].astype(np.float64)
    bad = ~np.isfinite(scale).all(1) | (scale < 0).any(1)
    if bad.any():
        raise ConfigError(f"{path}: scale: negative or non-finite value at Gaussian {int(np.flatnonzero(bad)[0])} "
                          f"({int(bad.sum())} Gaussians)")
    positive = scale[scale > 0]
    floor = 0.1 * positive.min() if positive.size else 1e-12
    log_scales = np.log(np.maximum(scale, floor)).astype(np.float32)
    rgba = v["rgba"].astype(np.float64)
    sh = ((rgba[:, None, :3] / 255.0 - 0.5) / SH_C0).astype(np.float32)
    a = np.clip(rgba[:, 3], _CODE_HALF, 255.0 - _CODE_HALF) / 255.0
    quats = ((v["rot"].astype(np.float64) - 128.0) / 128.0).astype(np.float32)
    data = SplatData(means, sh, np.log(a / (1.0 - a)).astype(np.float32), log_scales, quats)
    _validate(path, data)
    return data


def write_antimatter_splat(path: str | Path, data: SplatData) -> None:
    """Write antimatter15's `.splat` as its `convert.py` does (degree 0; sorted by its order, the
    largest and most opaque first), atomically: for tests and conversions."""
    n = len(data)
    order = np.argsort(-np.exp(data.log_scales.astype(np.float64).sum(1)) / (1.0 + np.exp(-data.opacity_logit.astype(np.float64))),
                       kind="stable")
    out = np.empty(n, _ANTIMATTER_DTYPE)
    out["position"] = data.means[order]
    out["scale"] = data.scales[order]
    colour = np.concatenate([0.5 + SH_C0 * data.sh[order, 0, :].astype(np.float64), data.opacities[order, None]], 1)
    out["rgba"] = (colour * 255).clip(0, 255).astype(np.uint8)
    out["rot"] = (data.unit_quats[order].astype(np.float64) * 128 + 128).clip(0, 255).astype(np.uint8)
    atomic_write_bytes(Path(path), out.tobytes())


def _element_dtype(path: Path, hdr: PlyHeader, el: PlyElement) -> np.dtype:
    if any(t == "list" for _, t in el.properties):
        raise ConfigError(f"{path}: element {el.name!r} has list properties (not a splat element)")
    bo = "<" if hdr.format == "ascii" else hdr.format
    return np.dtype([(n, bo + _PLY_TYPES[t]) for n, t in el.properties])


def _read_elements(path: Path, hdr: PlyHeader) -> dict[str, np.ndarray]:
    """Every element as a structured array; the data must be exactly as long as the header says."""
    raw = path.read_bytes()[hdr.data_offset:]
    out, pos = {}, 0
    if hdr.format == "ascii":
        lines = raw.decode("ascii", "replace").split("\n")
        for el in hdr.elements:
            dt = _element_dtype(path, hdr, el)
            rows = [ln.split() for ln in lines[pos : pos + el.count] if ln.strip()]
            if len(rows) != el.count:
                raise ConfigError(f"{path}: header says {el.count} {el.name} rows, the file holds {len(rows)}")
            try:
                vals = np.asarray(rows, np.float64)
            except ValueError:
                raise ConfigError(f"{path}: {el.name}: rows are not {len(dt.names)} numbers each") from None
            if vals.shape != (el.count, len(dt.names)):
                raise ConfigError(f"{path}: {el.name}: rows are not {len(dt.names)} numbers each")
            arr = np.empty(el.count, dt)
            for i, n in enumerate(dt.names):
                arr[n] = vals[:, i]
            out[el.name] = arr
            pos += el.count
        return out
    for el in hdr.elements:
        dt = _element_dtype(path, hdr, el)
        need = el.count * dt.itemsize
        if pos + need > len(raw):
            have = (len(raw) - pos) // dt.itemsize
            raise ConfigError(f"{path}: header says {el.count} {el.name} rows, the data holds {have}")
        out[el.name] = np.frombuffer(raw, dt, count=el.count, offset=pos)
        pos += need
    if pos != len(raw) and len(raw) - pos > 1:  # one stray newline is tolerated
        raise ConfigError(f"{path}: {len(raw) - pos} bytes after the last element (count mismatch in the header)")
    return out


def _col(v: np.ndarray, name: str) -> np.ndarray:
    return np.asarray(v[name], np.float32)


def _from_standard(path: Path, v: np.ndarray) -> SplatData:
    names = set(v.dtype.names)
    for p in _REQUIRED:
        if p not in names:
            raise ConfigError(f"{path}: vertex property {p!r} missing (a 3DGS splat needs {', '.join(_REQUIRED)})")
    n_rest = sum(1 for p in names if p.startswith("f_rest_"))
    k = n_rest // 3
    if n_rest % 3 or k + 1 not in (1, 4, 9, 16):
        raise ConfigError(f"{path}: {n_rest} f_rest properties is no SH degree (0, 9, 24 or 45 expected)")
    for i in range(n_rest):
        if f"f_rest_{i}" not in names:
            raise ConfigError(f"{path}: vertex property 'f_rest_{i}' missing ({n_rest} f_rest_* present)")
    n = len(v)
    sh = np.empty((n, k + 1, 3), np.float32)
    for c in range(3):
        sh[:, 0, c] = _col(v, f"f_dc_{c}")
        for j in range(k):
            sh[:, j + 1, c] = _col(v, f"f_rest_{c * k + j}")
    stack = lambda *ps: np.stack([_col(v, p) for p in ps], 1)
    normals = stack("nx", "ny", "nz") if {"nx", "ny", "nz"} <= names else None
    return SplatData(stack("x", "y", "z"), sh, _col(v, "opacity"), stack("scale_0", "scale_1", "scale_2"),
                     stack("rot_0", "rot_1", "rot_2", "rot_3"), normals)


def _unpack_111011(p: np.ndarray) -> np.ndarray:
    """uint32 -> (N, 3) in [0, 1]: 11 bits x, 10 bits y, 11 bits z (high to low)."""
    return np.stack([((p >> 21) & 2047) / 2047.0, ((p >> 11) & 1023) / 1023.0, (p & 2047) / 2047.0], 1)


def _unpack_8888(p: np.ndarray) -> np.ndarray:
    return np.stack([((p >> s) & 255) / 255.0 for s in (24, 16, 8, 0)], 1)


def _unpack_rot(p: np.ndarray) -> np.ndarray:
    """Smallest-three quaternion: 2 bits the index of the largest component (dropped, >= 0),
    three 10-bit components in [-1/sqrt2, 1/sqrt2]. -> (N, 4) w x y z."""
    norm = np.sqrt(2.0)
    small = np.stack([(((p >> s) & 1023) / 1023.0 - 0.5) * norm for s in (20, 10, 0)], 1)
    largest = (p >> 30).astype(np.int64)
    m = np.sqrt(np.maximum(0.0, 1.0 - (small**2).sum(1)))
    q = np.empty((len(p), 4))
    for i in range(4):
        sel = largest == i
        rest = [j for j in range(4) if j != i]
        q[sel, i] = m[sel]
        q[np.ix_(sel, rest)] = small[sel]
    return q


def _from_compressed(path: Path, hdr: PlyHeader, arrays: dict[str, np.ndarray]) -> SplatData:
    v, ch = arrays["vertex"], arrays["chunk"]
    for p in _PACKED:
        if p not in v.dtype.names:
            raise ConfigError(f"{path}: vertex property {p!r} missing (compressed 3DGS layout)")
    cnames = set(ch.dtype.names)
    for ax in "xyz":
        for p in (f"min_{ax}", f"max_{ax}", f"min_scale_{ax}", f"max_scale_{ax}"):
            if p not in cnames:
                raise ConfigError(f"{path}: chunk property {p!r} missing (compressed 3DGS layout)")
    n = len(v)
    if len(ch) != -(-n // _CHUNK):
        raise ConfigError(f"{path}: {len(ch)} chunks for {n} Gaussians (expected {-(-n // _CHUNK)} of {_CHUNK})")
    ci = np.arange(n) // _CHUNK
    cget = lambda p: np.asarray(ch[p], np.float64)[ci]
    lerp = lambda t, lo, hi: lo + t * (hi - lo)
    u32 = lambda p: np.asarray(v[p], np.uint32)
    pos = _unpack_111011(u32("packed_position"))
    means = np.stack([lerp(pos[:, i], cget(f"min_{a}"), cget(f"max_{a}")) for i, a in enumerate("xyz")], 1)
    sc = _unpack_111011(u32("packed_scale"))
    log_scales = np.stack([lerp(sc[:, i], cget(f"min_scale_{a}"), cget(f"max_scale_{a}")) for i, a in enumerate("xyz")], 1)
    col = _unpack_8888(u32("packed_color"))
    if {"min_r", "max_r"} <= cnames:  # newer exporters also quantise colour per chunk
        for i, c in enumerate("rgb"):
            col[:, i] = lerp(col[:, i], cget(f"min_{c}"), cget(f"max_{c}"))
    o = np.clip(col[:, 3], 1e-6, 1 - 1e-6)
    k = 0
    sh_el = arrays.get("sh")
    if sh_el is not None:
        n_rest = len(sh_el.dtype.names)
        k = n_rest // 3
        if n_rest % 3 or k + 1 not in (4, 9, 16) or len(sh_el) != n:
            raise ConfigError(f"{path}: sh element: {n_rest} properties x {len(sh_el)} rows is no SH degree for {n} Gaussians")
    sh = np.zeros((n, k + 1, 3), np.float32)
    sh[:, 0] = (col[:, :3] - 0.5) / SH_C0
    for c in range(3):
        for j in range(k):
            q = np.asarray(sh_el[f"f_rest_{c * k + j}"], np.float64)
            unit = np.where(q == 0, 0.0, (q + 0.5) / 256.0)  # PlayCanvas: byte 0 is -4 exactly
            sh[:, j + 1, c] = (unit - 0.5) * (2 * _SH_RANGE)
    return SplatData(means.astype(np.float32), sh, np.log(o / (1 - o)).astype(np.float32),
                     log_scales.astype(np.float32), _unpack_rot(u32("packed_rotation")).astype(np.float32))


def _validate(path: Path, d: SplatData) -> None:
    fields = {"x y z": d.means, "f_dc/f_rest": d.sh, "opacity": d.opacity_logit, "scale_0..2": d.log_scales,
              "rot_0..3": d.quats}
    for name, a in fields.items():
        bad = ~np.isfinite(a.reshape(len(d), -1)).all(1) if len(d) else np.zeros(0, bool)
        if bad.any():
            raise ConfigError(f"{path}: {name}: non-finite value at Gaussian {int(np.flatnonzero(bad)[0])}"
                              f" ({int(bad.sum())} Gaussians)")
    qn = np.linalg.norm(d.quats.astype(np.float64), axis=1)
    zero = ~(qn > 1e-12)
    if zero.any():
        raise ConfigError(f"{path}: rot_0..3: zero-norm quaternion at Gaussian {int(np.flatnonzero(zero)[0])}"
                          f" ({int(zero.sum())} Gaussians)")


# --- writer ----------------------------------------------------------------------------------
def write_splat(path: str | Path, data: SplatData, *, float16: bool = False, overwrite: bool = True) -> None:
    """Write INRIA's standard layout (binary little endian; float32, or `half` properties with
    float16=True), atomically. Normals are written (zeros when `data` has none), as INRIA does."""
    path = Path(path)
    if path.exists() and not overwrite:
        raise ConfigError(f"{path}: exists (pass overwrite=True to replace it)")
    k = data.sh.shape[1] - 1
    names = ["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2"]
    names += [f"f_rest_{i}" for i in range(3 * k)]
    names += ["opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3"]
    n = len(data)
    normals = data.normals if data.normals is not None else np.zeros((n, 3), np.float32)
    rest = data.sh[:, 1:, :].transpose(0, 2, 1).reshape(n, 3 * k)  # channel-major, as INRIA
    cols = np.concatenate([data.means, normals, data.sh[:, 0, :], rest, data.opacity_logit[:, None],
                           data.log_scales, data.quats], 1)
    dt = "<f2" if float16 else "<f4"
    body = np.ascontiguousarray(cols.astype(dt))
    ptype = "half" if float16 else "float"
    header = "ply\nformat binary_little_endian 1.0\n" + f"element vertex {n}\n"
    header += "".join(f"property {ptype} {p}\n" for p in names) + "end_header\n"
    atomic_write_bytes(path, header.encode("ascii") + body.tobytes())



# --- INRIA's cameras.json (written beside the point cloud by the 3DGS trainer) ----------------------
def read_inria_cameras(path: str | Path) -> list:
    """The training cameras of a 3DGS output folder: a JSON list of {width, height, position
    (camera centre), rotation (3x3 camera-to-world, COLMAP/OpenCV axes), fx, fy}, principal
    point at the image centre (INRIA's `camera_to_JSON`). -> list of `Camera`."""
    import json

    from ..cameras import Camera

    path = Path(path)
    try:
        items = json.loads(path.read_text())
    except (OSError, ValueError) as e:
        raise ConfigError(f"{path}: cannot read cameras ({type(e).__name__}: {e})") from None
    if not isinstance(items, list) or not items:
        raise ConfigError(f"{path}: expected a non-empty JSON list of cameras")
    cams = []
    for i, c in enumerate(items):
        try:
            w, h = int(c["width"]), int(c["height"])
            rot = np.asarray(c["rotation"], np.float64).reshape(3, 3)
            pos = np.asarray(c["position"], np.float64).reshape(3)
            fx, fy = float(c["fx"]), float(c["fy"])
        except (KeyError, TypeError, ValueError) as e:
            raise ConfigError(f"{path}: camera {i}: missing or malformed field ({type(e).__name__}: {e})") from None
        c2w = np.eye(4)
        c2w[:3, :3] = rot
        c2w[:3, 3] = pos
        try:
            cams.append(Camera(fx=fx, fy=fy, cx=w / 2.0, cy=h / 2.0, width=w, height=h, c2w=c2w))
        except ConfigError as e:
            raise ConfigError(f"{path}: camera {i}: {e}") from None
    return cams


def write_inria_cameras(path: str | Path, cameras) -> None:
    """Write cameras (principal point at the image centre) as INRIA's cameras.json, atomically."""
    import json

    items = []
    for i, c in enumerate(cameras):
        if abs(c.cx - c.width / 2.0) > 1e-6 or abs(c.cy - c.height / 2.0) > 1e-6:
            raise ConfigError(f"camera {i}: cameras.json has no principal point; it must be the image centre")
        items.append({"id": i, "img_name": f"{i:05d}", "width": c.width, "height": c.height,
                      "position": c.c2w[:3, 3].tolist(), "rotation": c.c2w[:3, :3].tolist(),
                      "fy": float(c.fy), "fx": float(c.fx)})
    atomic_write_bytes(Path(path), json.dumps(items).encode())
