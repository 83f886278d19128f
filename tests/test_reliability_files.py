"""Hostile files: a hypothesis fuzz of every reader, judged by what escapes, how long, how much memory.

Each example is one file, either a valid seed file of some format with a few byte-level mutations
(bit flips, overwritten bytes, inserted tokens such as ``nan`` or ``-1``, packed extreme int32s,
truncations, deletions, duplicated runs), or a file built from a small grammar of that format's
header with hostile values (huge, negative and non-integer counts, wrong property types, lying npy
shapes and dtypes, zip members that lie about their size). For every file:

* the format's reader, called directly, returns or raises ``PolysimError`` (its own checks, not
  ``load``'s safety net, must catch the problem, so the message says what is wrong);
* ``polysim.io.load`` returns a finite cloud with unit normals or raises ``PolysimError``, and its
  message is not the safety net's "not enough memory" (a lying header must be refused, not tried);
* it finishes within ``HANG_SECONDS`` (a SIGALRM that raises a ``BaseException`` the safety net
  cannot swallow), allocates at most ``PEAK_BYTES`` as counted by tracemalloc (numpy reports its
  buffers there), and runs under an address-space limit ``AS_MARGIN`` above the process's current
  size, so an allocation the tracer cannot see fails too.

The readers ``polysim export`` and ``polysim check`` reach through ``exporters.read_parts`` (OBJ
objects, ``.polytopes.json``, glTF collider metadata) are fuzzed the same way at the end: byte
mutations of seed files and grammars of hostile JSON values at every collider and polytope field.

``tests/test_io.py`` has a small seeded byte fuzz of the same seeds; this one adds the header
grammars, npy/npz, STL and text formats, packed-integer mutations, and the time/memory bounds.
Deterministic (``derandomize=True``, no example database), a fixed number of examples per family.
"""

from __future__ import annotations

import io
import json
import resource
import signal
import struct
import tracemalloc
import zipfile
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from polysim.errors import PolysimError
from polysim.io import READERS, load
from polysim.evaluation.shapes import get_solid, sample_surface

HANG_SECONDS = 10
PEAK_BYTES = 64 << 20
AS_MARGIN = 1536 << 20
EXAMPLES = 150

FUZZ = settings(
    max_examples=EXAMPLES,
    derandomize=True,
    database=None,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture, HealthCheck.data_too_large],
)


class Hang(BaseException):
    """Raised by the alarm; a BaseException so that ``load``'s ``except Exception`` cannot hide it."""


def _alarm(signum, frame):
    raise Hang(f"no result after {HANG_SECONDS} s")


def _vm_size() -> int:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmSize:"):
            return int(line.split()[1]) * 1024
    raise RuntimeError("no VmSize in /proc/self/status")


@pytest.fixture(scope="module")
def guarded():
    """Alarm handler installed and RLIMIT_AS lowered to the current size + AS_MARGIN for the module."""
    previous = signal.signal(signal.SIGALRM, _alarm)
    soft, hard = resource.getrlimit(resource.RLIMIT_AS)
    limit = _vm_size() + AS_MARGIN
    if hard != resource.RLIM_INFINITY:
        limit = min(limit, hard)
    resource.setrlimit(resource.RLIMIT_AS, (limit, hard))
    yield
    resource.setrlimit(resource.RLIMIT_AS, (soft, hard))
    signal.signal(signal.SIGALRM, previous)


OUTCOMES: dict[str, dict[str, int]] = {}


@contextmanager
def bounded(data: bytes, family: str):
    """Run the block under the alarm and tracemalloc, then check its peak against ``PEAK_BYTES``."""
    tracemalloc.start()
    signal.alarm(HANG_SECONDS)
    try:
        yield
    finally:
        signal.alarm(0)
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
    assert peak <= PEAK_BYTES, f"{family}: {peak / 2**20:.0f} MiB allocated for a {len(data)}-byte file"


def judge(folder: Path, suffix: str, data: bytes, family: str) -> None:
    """Write ``data`` as a ``suffix`` file and check the reader and ``load`` on it (see module doc)."""
    path = folder / f"fuzz{suffix}"
    path.write_bytes(data)
    counts = OUTCOMES.setdefault(family, {"ok": 0, "error": 0})
    with bounded(data, family):
        try:
            READERS[suffix](path)
        except PolysimError as exc:
            assert "\n" not in str(exc)
        try:
            cloud = load(path, n_samples=300)
        except PolysimError as exc:
            message = str(exc)
            assert "\n" not in message and str(path) in message
            assert "not enough memory" not in message, message
            counts["error"] += 1
        else:
            assert len(cloud) >= 4 and np.all(np.isfinite(cloud.points))
            assert np.allclose(np.linalg.norm(cloud.normals, axis=1), 1.0, atol=1e-6)
            counts["ok"] += 1


# ------------------------------------------------------------------------------------ seed files
CUBE = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], dtype=float)
QUADS = [[0, 1, 3, 2], [4, 6, 7, 5], [0, 4, 5, 1], [2, 3, 7, 6], [0, 2, 6, 4], [1, 5, 7, 3]]
TRIS = np.array([t for q in QUADS for t in ([q[0], q[1], q[2]], [q[0], q[2], q[3]])])


def _cloud(n: int = 80):
    cloud = sample_surface(get_solid("l_bracket"), n, random_state=0)
    return cloud.points, cloud.normals


def _ply(points, normals=None, faces=None, fmt="ascii") -> bytes:
    out = io.BytesIO()
    names = ["x", "y", "z"] + ([] if normals is None else ["nx", "ny", "nz"])
    header = ["ply", f"format {fmt} 1.0", f"element vertex {len(points)}"] + [f"property float {n}" for n in names]
    if faces is not None:
        header += [f"element face {len(faces)}", "property list uchar int vertex_indices"]
    out.write(("\n".join(header + ["end_header"]) + "\n").encode())
    table = points if normals is None else np.hstack([points, normals])
    if fmt == "ascii":
        np.savetxt(out, table, fmt="%.6g")
        if faces is not None:
            np.savetxt(out, np.hstack([np.full((len(faces), 1), 3), faces]), fmt="%d")
    else:
        order = "<" if fmt == "binary_little_endian" else ">"
        out.write(table.astype(order + "f4").tobytes())
        if faces is not None:
            rows = np.zeros(len(faces), dtype=[("n", "u1"), ("v", order + "i4", (3,))])
            rows["n"], rows["v"] = 3, faces
            out.write(rows.tobytes())
    return out.getvalue()


def _vg(points, normals, groups: int = 2) -> bytes:
    n = len(points)
    text = [f"num_points: {n}", " ".join(f"{v:.6g}" for v in points.ravel()), "num_colors: 0",
            f"num_normals: {n}", " ".join(f"{v:.6g}" for v in normals.ravel()), f"num_groups: {groups}"]  # fmt: skip
    for g in range(groups):
        idx = range(g * 10, g * 10 + 10)
        text += ["group_type: 0", "num_group_parameters: 4", "group_parameters: 0 0 1 -0.5",
                 f"group_label: g{g}", "group_color: 1 0 0", "group_num_point: 10",
                 " ".join(map(str, idx)), "num_children: 0"]  # fmt: skip
    return ("\n".join(text) + "\n").encode()


def _bvg(points, normals, groups: int = 2) -> bytes:
    n = len(points)
    out = struct.pack("<i", n) + points.astype("<f4").tobytes() + struct.pack("<i", 0)
    out += struct.pack("<i", n) + normals.astype("<f4").tobytes() + struct.pack("<i", groups)
    for g in range(groups):
        out += struct.pack("<ii", 0, 4) + np.array([0, 0, 1, -0.5], "<f4").tobytes()
        out += struct.pack("<i", 2) + b"g%d" % g + np.ones(3, "<f4").tobytes()
        out += struct.pack("<i", 10) + np.arange(g * 10, g * 10 + 10, dtype="<i4").tobytes() + struct.pack("<i", 0)
    return out


def _stl_binary() -> bytes:
    rows = np.zeros(len(TRIS), dtype=[("n", "<f4", 3), ("v", "<f4", (3, 3)), ("a", "<u2")])
    rows["v"] = CUBE[TRIS]
    return bytes(80) + struct.pack("<I", len(TRIS)) + rows.tobytes()


def _stl_ascii() -> bytes:
    lines = ["solid cube"]
    for tri in CUBE[TRIS]:
        lines += ["facet normal 0 0 0", "outer loop"] + [f"vertex {x:g} {y:g} {z:g}" for x, y, z in tri]
        lines += ["endloop", "endfacet"]
    return ("\n".join(lines + ["endsolid cube"]) + "\n").encode()


def _npy(array: np.ndarray) -> bytes:
    out = io.BytesIO()
    np.save(out, array, allow_pickle=False)
    return out.getvalue()


def _npz(compress: bool, **arrays) -> bytes:
    out = io.BytesIO()
    (np.savez_compressed if compress else np.savez)(out, **arrays)
    return out.getvalue()


def _seeds() -> dict[str, tuple[str, bytes]]:
    pts, nrm = _cloud()
    vertex_lines = "\n".join(" ".join(f"{v:g}" for v in c) for c in CUBE)
    return {
        "ply_ascii": (".ply", _ply(pts, nrm)),
        "ply_le": (".ply", _ply(pts, nrm, fmt="binary_little_endian")),
        "ply_be": (".ply", _ply(pts, fmt="binary_big_endian")),
        "ply_mesh_ascii": (".ply", _ply(CUBE, faces=TRIS)),
        "ply_mesh_le": (".ply", _ply(CUBE, faces=TRIS, fmt="binary_little_endian")),
        "obj": (".obj", ("\n".join(f"v {x:g} {y:g} {z:g}" for x, y, z in CUBE) + "\n"
                         + "\n".join("f " + " ".join(f"{i + 1}/1/1" for i in q) for q in QUADS) + "\n").encode()),
        "off": (".off", (f"OFF\n8 6 0\n{vertex_lines}\n" + "\n".join("4 " + " ".join(map(str, q)) for q in QUADS) + "\n").encode()),
        "stl_binary": (".stl", _stl_binary()),
        "stl_ascii": (".stl", _stl_ascii()),
        "vg": (".vg", _vg(pts, nrm)),
        "bvg": (".bvg", _bvg(pts, nrm)),
        "xyz": (".xyz", "\n".join(" ".join(f"{v:.6g}" for v in row) for row in np.hstack([pts, nrm])).encode() + b"\n"),
        "csv": (".csv", ("x,y,z\n" + "\n".join(",".join(f"{v:.6g}" for v in row) for row in pts)).encode() + b"\n"),
        "npy": (".npy", _npy(np.hstack([pts, nrm]))),
        "npz": (".npz", _npz(False, points=pts, normals=nrm)),
        "npz_deflate": (".npz", _npz(True, points=pts)),
    }  # fmt: skip


SEEDS = _seeds()

# ------------------------------------------------------------------------------ byte mutations
TOKENS = [
    b"nan", b"-nan", b"inf", b"-inf", b"1e308", b"-1e308", b"1e-320", b"-1", b"-0", b"0", b"3",
    b"4294967295", b"2147483648", b"99999999999999999999", b"1e9", b"0x10", b"\x00", b"\xff",
    b"\n", b"\r\n", b" ", b",", b"#", b"/", b"end_header\n", b"element face 2\n",
    b"property list uchar int vertex_indices\n", b"property uchar x\n", b"property list int float nx\n",
    b"f 1 2 99\n", b"f -99 1 2\n", b"v 1 2\n", b"num_groups: 3\n", b"num_children: 1000000000\n", b"OFF\n",
    b"solid ", b"facet", b"vertex 1 2 nan\n",
]  # fmt: skip
INT32S = [-1, -(2**31), 2**31 - 1, 0, 1, 3, 7, 255, 65536, 10**6, 10**9]

position = st.floats(0.0, 1.0, exclude_max=True)
mutation = st.one_of(
    st.tuples(st.just("flip"), position, st.integers(0, 7)),
    st.tuples(st.just("set"), position, st.integers(0, 255)),
    st.tuples(st.just("insert"), position, st.sampled_from(TOKENS)),
    st.tuples(st.just("int32"), position, st.sampled_from(INT32S)),
    st.tuples(st.just("truncate"), position, st.just(0)),
    st.tuples(st.just("delete"), position, st.integers(1, 64)),
    st.tuples(st.just("repeat"), position, st.integers(1, 256)),
)


def mutate(data: bytes, steps) -> bytes:
    buf = bytearray(data)
    for kind, where, arg in steps:
        if not buf:
            break
        at = int(where * len(buf))
        if kind == "flip":
            buf[at] ^= 1 << arg
        elif kind == "set":
            buf[at] = arg
        elif kind == "insert":
            buf[at:at] = arg
        elif kind == "int32":
            at -= at % 4
            buf[at : at + 4] = struct.pack("<i", arg)
        elif kind == "truncate":
            del buf[at:]
        elif kind == "delete":
            del buf[at : at + arg]
        else:
            buf[at:at] = buf[at : at + arg]
    return bytes(buf)


@pytest.mark.slow
@pytest.mark.parametrize("family", sorted(SEEDS))
def test_mutated_seed_files(family, tmp_path, guarded):
    suffix, seed = SEEDS[family]

    @FUZZ
    @given(st.lists(mutation, min_size=1, max_size=6))
    def run(steps):
        judge(tmp_path, suffix, mutate(seed, steps), family)

    run()
    counts = OUTCOMES[family]  # the mutations were neither all fatal nor all harmless
    assert counts["ok"] > 0 and counts["error"] > 0, counts


# ----------------------------------------------------------------------------- header grammars
COUNT = st.one_of(
    st.integers(0, 12).map(str),
    st.sampled_from(["-1", "-400000000", "400000000", "500000001", "99999999999999999999", "1e3", "0x10", "",
                     "nan", "3.5", "٣"]),
)  # fmt: skip
PLY_TYPES = ["char", "uchar", "short", "ushort", "int", "uint", "float", "double", "int8", "uint8", "int16",
             "float32", "float64", "quad", "string", ""]  # fmt: skip
PLY_NAMES = ["x", "y", "z", "nx", "ny", "nz", "vertex_indices", "vertex_index", "red", "x"]
ply_property = st.one_of(
    st.builds(lambda t, n: f"property {t} {n}", st.sampled_from(PLY_TYPES), st.sampled_from(PLY_NAMES)),
    st.builds(lambda c, t, n: f"property list {c} {t} {n}", st.sampled_from(PLY_TYPES), st.sampled_from(PLY_TYPES),
              st.sampled_from(PLY_NAMES)),
)  # fmt: skip
ply_element = st.builds(
    lambda name, count, props: "\n".join([f"element {name} {count}", *props]),
    st.sampled_from(["vertex", "face", "edge", "vertex", "material"]), COUNT, st.lists(ply_property, max_size=7),
)
ply_format = st.sampled_from(["ascii", "binary_little_endian", "binary_big_endian", "binary", "ASCII", ""])
ascii_token = st.sampled_from(["0", "1", "-1", "0.5", "3", "4", "nan", "inf", "1e308", "x", "99999999999", "2"])
ascii_body = st.lists(st.lists(ascii_token, max_size=8).map(" ".join), max_size=40).map("\n".join)
PLY_XYZ = "element vertex 6\nproperty float x\nproperty float y\nproperty float z"
VERTS6 = "0 0 0\n1 0 0\n0 1 0\n0 0 1\n1 1 0\n1 0 1\n"


@st.composite
def ply_files(draw) -> bytes:
    fmt = draw(ply_format)
    elements = draw(st.lists(st.one_of(ply_element, st.just(PLY_XYZ)), min_size=1, max_size=4))
    header = f"ply\nformat {fmt} 1.0\n" + "\n".join(elements) + "\nend_header\n"
    if fmt == "ascii" or draw(st.booleans()):
        body = (VERTS6 if draw(st.booleans()) else "") + draw(ascii_body)
        return (header + body).encode()
    return header.encode() + draw(st.binary(max_size=600))


@st.composite
def off_files(draw) -> bytes:
    magic = draw(st.sampled_from(["OFF", "COFF", "NOFF", "off", "OFF3"]))
    nv, nf = draw(COUNT), draw(COUNT)
    inline = draw(st.booleans())
    lines = [f"{magic} {nv} {nf} 0"] if inline else [magic, f"{nv} {nf} {draw(COUNT)}"]
    lines += draw(st.lists(st.lists(ascii_token, min_size=0, max_size=5).map(" ".join), max_size=12))
    lines += draw(st.lists(st.builds(lambda k, idx: " ".join([k, *idx]), COUNT, st.lists(COUNT, max_size=6)), max_size=8))
    return "\n".join(lines).encode()


obj_line = st.one_of(
    st.builds(lambda a: "v " + " ".join(a), st.lists(ascii_token, max_size=5)),
    st.builds(lambda a: "f " + " ".join(a), st.lists(st.sampled_from(
        ["1", "2", "3", "4", "-1", "-9", "0", "99", "1/1", "2//3", "3/4/5", "//", "a", "9999999999999999999999"]),
        max_size=6)),
    st.sampled_from(["vn 0 0 1", "vt 0 0", "o part", "g a b", "usemtl x", "# c", "s off", ""]),
)  # fmt: skip


def vg_text(draw) -> bytes:
    lines = [f"num_points: {draw(COUNT)}", draw(ascii_body), f"num_colors: {draw(COUNT)}", draw(ascii_body),
             f"num_normals: {draw(COUNT)}", draw(ascii_body), f"num_groups: {draw(COUNT)}"]  # fmt: skip
    for _ in range(draw(st.integers(0, 3))):
        lines += [f"group_type: {draw(COUNT)}", f"num_group_parameters: {draw(COUNT)}",
                  "group_parameters: " + " ".join(draw(st.lists(ascii_token, max_size=5))), "group_label: g",
                  "group_color: 1 0 0", f"group_num_point: {draw(COUNT)}", draw(ascii_body),
                  f"num_children: {draw(COUNT)}"]  # fmt: skip
    if draw(st.booleans()):
        lines = draw(st.permutations(lines))
    return "\n".join(lines).encode()


vg_files = st.composite(vg_text)()
int32 = st.one_of(st.integers(0, 12), st.sampled_from(INT32S))


@st.composite
def bvg_files(draw) -> bytes:
    out = b""
    for _ in range(draw(st.integers(1, 12))):
        if draw(st.booleans()):
            out += struct.pack("<i", draw(int32))
        else:
            out += np.array(draw(st.lists(st.floats(width=32, allow_nan=True), max_size=24)), "<f4").tobytes()
    return out


@st.composite
def stl_files(draw) -> bytes:
    if draw(st.booleans()):
        declared = draw(st.one_of(st.integers(0, 14), st.sampled_from([2**32 - 1, 2**31, 10**8])))
        body = draw(st.binary(max_size=800))
        head = draw(st.sampled_from([bytes(80), b"solid " + bytes(74)]))
        return head + struct.pack("<I", declared) + body
    facets = draw(st.lists(st.lists(st.builds(lambda a: "vertex " + " ".join(a), st.lists(ascii_token, max_size=4)),
                                    max_size=4), max_size=12))  # fmt: skip
    return ("solid x\n" + "\n".join("facet normal 0 0 1\nouter loop\n" + "\n".join(f) + "\nendloop\nendfacet"
                                    for f in facets) + "\nendsolid x\n").encode()  # fmt: skip


xyz_row = st.lists(ascii_token, max_size=8).map(" ".join)
xyz_files = st.builds(
    lambda head, rows, sep: (head + "\n".join(r.replace(" ", sep) for r in rows)).encode(),
    st.sampled_from(["", "x y z\n", "# comment\n", "x,y,z\n", "\ufeffx y z\n"]), st.lists(xyz_row, max_size=40),
    st.sampled_from([" ", ",", "\t", ";"]),
)
NPY_DESCR = ["<f8", "<f4", ">f8", "<f2", "<i8", "|u1", "|b1", "|O", "<c16", "<U3", "|S4", "|V8", "<M8[s]",
             [("x", "<f8"), ("y", "<f8"), ("z", "<f8")], "<f16"]  # fmt: skip
npy_shape = st.one_of(
    st.tuples(st.integers(0, 40), st.sampled_from([3, 6, 4, 0])),
    st.tuples(st.sampled_from([10**12, 2**62, -1, 10**9]), st.sampled_from([3, 6])),
    st.lists(st.integers(0, 6), max_size=4).map(tuple),
)


@st.composite
def npy_members(draw) -> bytes:
    header = {"descr": draw(st.sampled_from(NPY_DESCR)), "fortran_order": draw(st.booleans()),
              "shape": draw(npy_shape)}  # fmt: skip
    text = repr(header) if draw(st.integers(0, 9)) else draw(st.sampled_from(
        ["{'descr': '<f8', 'fortran_order': False, 'shape': (3,3), }", "{'descr': '<f8'}", "[1, 2]",
         "{'descr': '<f8', 'fortran_order': False, 'shape': (__import__('os'),)}", "{'descr'"]))  # fmt: skip
    text += " " * (-(len(text) + 11) % 64) + "\n"
    version = draw(st.sampled_from([(1, 0), (2, 0), (3, 0), (9, 9)]))
    size = struct.pack("<H" if version[0] == 1 else "<I", len(text))
    body = draw(st.one_of(st.binary(max_size=600), st.builds(lambda k: np.arange(k, dtype="<f8").tobytes(),
                                                             st.integers(0, 200))))  # fmt: skip
    return b"\x93NUMPY" + bytes(version) + size + text.encode("latin-1") + body


@st.composite
def npz_files(draw) -> bytes:
    out = io.BytesIO()
    method = draw(st.sampled_from([zipfile.ZIP_STORED, zipfile.ZIP_DEFLATED]))
    with zipfile.ZipFile(out, "w", method) as archive:
        names = draw(st.lists(st.sampled_from(["points.npy", "normals.npy", "a.npy", "points", "../x.npy"]),
                              max_size=3, unique=True))  # fmt: skip
        for name in names:
            archive.writestr(name, draw(npy_members()))
    data = out.getvalue()
    if draw(st.booleans()):  # lie about an uncompressed size in the central directory
        at = data.rfind(b"PK\x01\x02")
        if at >= 0:
            data = data[: at + 24] + struct.pack("<I", draw(st.sampled_from([0, 1, 2**32 - 1]))) + data[at + 28 :]
    return data


GRAMMARS = {
    "ply": (".ply", ply_files()),
    "off": (".off", off_files()),
    "obj": (".obj", st.lists(obj_line, max_size=30).map(lambda ls: "\n".join(ls).encode())),
    "vg": (".vg", vg_files),
    "bvg": (".bvg", bvg_files()),
    "stl": (".stl", stl_files()),
    "xyz": (".xyz", xyz_files),
    "txt": (".txt", xyz_files),
    "npy": (".npy", npy_members()),
    "npz": (".npz", npz_files()),
}


@pytest.mark.slow
@pytest.mark.parametrize("family", sorted(GRAMMARS))
def test_hostile_headers(family, tmp_path, guarded):
    suffix, files = GRAMMARS[family]

    @FUZZ
    @given(files)
    def run(data):
        judge(tmp_path, suffix, data, "grammar-" + family)

    run()
    assert OUTCOMES["grammar-" + family]["error"] > 0


def test_npy_pickles_are_never_loaded(tmp_path):
    """An object array (a pickle) in .npy or .npz is refused before numpy would unpickle it."""
    payload = np.array([{"x": 1}, None], dtype=object)
    out = io.BytesIO()
    np.save(out, payload, allow_pickle=True)
    (tmp_path / "p.npy").write_bytes(out.getvalue())
    out = io.BytesIO()
    np.savez(out, points=payload)
    (tmp_path / "p.npz").write_bytes(out.getvalue())
    for name in ("p.npy", "p.npz"):
        with pytest.raises(PolysimError, match="no pickles"):
            load(tmp_path / name)


def test_an_npz_needing_a_newer_zip_version_is_a_one_line_error(tmp_path):
    """zipfile raises NotImplementedError for an archive that asks for a zip version it lacks
    (found by the mutation fuzz: a central directory claiming version 6.4)."""
    out = io.BytesIO()
    np.savez(out, points=np.random.default_rng(0).random((20, 3)))
    data = bytearray(out.getvalue())
    data[data.find(b"PK\x01\x02") + 6] = 64  # the central directory's "version needed to extract"
    (tmp_path / "v64.npz").write_bytes(bytes(data))
    with pytest.raises(PolysimError, match="v64.npz: not a valid .npz archive: zip file version 6.4"):
        load(tmp_path / "v64.npz")


def test_the_memory_guard_is_armed(guarded):
    """Under the fuzz's address-space limit an allocation of twice the margin fails (so the
    'not enough memory' check above would catch a reader that tried one)."""
    with pytest.raises(MemoryError):
        np.ones(2 * AS_MARGIN // 8)


# ------------------------------------------------------------------- parts readers (export, check)
# ``polysim export`` and ``polysim check`` read convex parts through ``exporters.read_parts``: OBJ
# objects, ``.polytopes.json`` and glTF collider metadata (KHR_physics_rigid_bodies/OMI_physics_*).
# Same bounds as above; every file must give finite, solid parts or a one-line PolysimError naming it.
PARTS_EXAMPLES = 100


def judge_parts(folder: Path, name: str, data: bytes, family: str) -> None:
    from exporters import read_parts

    path = folder / name
    path.write_bytes(data)
    counts = OUTCOMES.setdefault(family, {"ok": 0, "error": 0})
    with bounded(data, family):
        try:
            parts = read_parts(path)
        except PolysimError as exc:
            message = str(exc)
            assert "\n" not in message and str(path) in message, message
            counts["error"] += 1
        else:
            assert parts and all(np.all(np.isfinite(p.vertices)) and len(p.faces) >= 4 for p in parts)
            counts["ok"] += 1


def _parts_obj() -> bytes:
    lines = []
    for k, shift in enumerate((0.0, 2.0)):
        lines.append(f"o part{k}")
        lines += [f"v {x + shift:g} {y:g} {z:g}" for x, y, z in CUBE]
        lines += ["f " + " ".join(str(8 * k + i + 1) for i in q) for q in QUADS]
    return ("\n".join(lines) + "\n").encode()


def _polytopes_doc() -> dict:
    tris = TRIS.tolist()
    return {"schema": 1, "units": "m", "polytopes": [
        {"vertices": CUBE.tolist(), "faces": tris},
        {"planes": [[1, 0, 0, 3], [-1, 0, 0, -2], [0, 1, 0, 1], [0, -1, 0, 0], [0, 0, 1, 1], [0, 0, -1, 0]]},
    ]}


def _parts_glb() -> bytes:
    import tempfile

    from exporters import export

    with tempfile.TemporaryDirectory() as tmp:
        return export([get_solid("two_boxes").parts[i].mesh() for i in (0, 1)], tmp, "m",
                      formats=("gltf",))["gltf"].read_bytes()


PARTS_SEEDS = {
    "parts_obj": ("parts.obj", _parts_obj()),
    "parts_polytopes_json": ("parts.polytopes.json", json.dumps(_polytopes_doc()).encode()),
    "parts_glb": ("parts.glb", _parts_glb()),
}


@pytest.mark.parametrize("family", sorted(PARTS_SEEDS))
def test_mutated_parts_files(family, tmp_path, guarded):
    name, seed = PARTS_SEEDS[family]

    @settings(FUZZ, max_examples=PARTS_EXAMPLES)
    @given(st.lists(mutation, min_size=1, max_size=6))
    def run(steps):
        judge_parts(tmp_path, name, mutate(seed, steps), family)

    run()
    counts = OUTCOMES[family]
    assert counts["ok"] > 0 and counts["error"] > 0, counts


# JSON values a hostile file may put anywhere: wrong types, huge/negative/non-integer numbers, ragged lists.
json_scalar = st.one_of(
    st.none(), st.booleans(), st.integers(-(10**20), 10**20), st.sampled_from([-7, -1, 0, 1, 2, 3, 7, 99]),
    st.floats(allow_nan=False, allow_infinity=False), st.sampled_from([1e300, -1e300, 1e-300, 0.5]),
    st.text(max_size=4),
)
json_value = st.recursive(json_scalar, lambda inner: st.one_of(
    st.lists(inner, max_size=5), st.dictionaries(st.sampled_from(["vertices", "faces", "planes", "node", "shape",
                                                                   "type", "x"]), inner, max_size=3)), max_leaves=12)
coordinate = st.one_of(st.floats(-2, 2, allow_nan=False), json_scalar)
row3 = st.lists(coordinate, min_size=2, max_size=4)


@st.composite
def polytopes_files(draw) -> bytes:
    doc = _polytopes_doc()
    items = doc["polytopes"]
    for _ in range(draw(st.integers(1, 4))):
        which = draw(st.integers(0, len(items) - 1)) if items else 0
        kind = draw(st.sampled_from(["item", "vertex", "face", "plane", "field", "list"]))
        if kind == "item" or not items:
            items.insert(which, draw(json_value))
        elif not isinstance(items[which], dict):
            continue
        elif kind == "vertex" and "vertices" in items[which]:
            v = items[which]["vertices"]
            v[draw(st.integers(0, len(v) - 1))] = draw(row3)
        elif kind == "face" and "faces" in items[which]:
            f = items[which]["faces"]
            f[draw(st.integers(0, len(f) - 1))] = draw(st.lists(json_scalar, min_size=2, max_size=4))
        elif kind == "plane" and "planes" in items[which]:
            p = items[which]["planes"]
            p[draw(st.integers(0, len(p) - 1))] = draw(st.lists(coordinate, min_size=3, max_size=5))
        elif kind == "field":
            items[which][draw(st.sampled_from(["vertices", "faces", "planes"]))] = draw(json_value)
        else:
            doc["polytopes"] = draw(st.one_of(json_value, st.just(items)))
    return json.dumps(doc, allow_nan=False).encode()


GLB_PATHS = [("nodes",), ("extensions",), ("nodes", 1), ("nodes", 1, "extensions"),
             ("nodes", 1, "extensions", "KHR_physics_rigid_bodies"),
             ("nodes", 1, "extensions", "KHR_physics_rigid_bodies", "collider"),
             ("nodes", 1, "extensions", "KHR_physics_rigid_bodies", "collider", "geometry"),
             ("nodes", 1, "extensions", "KHR_physics_rigid_bodies", "collider", "geometry", "node"),
             ("nodes", 2, "extensions", "OMI_physics_body", "collider", "shape"),
             ("extensions", "OMI_physics_shape"), ("extensions", "OMI_physics_shape", "shapes"),
             ("extensions", "OMI_physics_shape", "shapes", 0), ("nodes", 0, "name"), ("nodes", 1, "name")]


def _holds(container, key) -> bool:
    if isinstance(container, dict):
        return key in container
    return isinstance(container, list) and isinstance(key, int) and key < len(container)


@st.composite
def glb_collider_files(draw) -> bytes:
    from exporters.gltf import read_glb_json

    data = PARTS_SEEDS["parts_glb"][1]
    doc = read_glb_json(data)
    for _ in range(draw(st.integers(1, 3))):
        path = draw(st.sampled_from(GLB_PATHS))
        target = doc
        for key in path[:-1]:
            if not _holds(target, key):
                break
            target = target[key]
        else:
            if isinstance(target, dict) or _holds(target, path[-1]):
                target[path[-1]] = draw(json_value)
    length = struct.unpack_from("<I", data, 12)[0]
    chunk = json.dumps(doc).encode()
    chunk += b" " * (-len(chunk) % 4)
    body = struct.pack("<I4s", len(chunk), b"JSON") + chunk + data[20 + length:]
    return struct.pack("<4sII", b"glTF", 2, 12 + len(body)) + body


PARTS_GRAMMARS = {
    "polytopes_json": ("parts.polytopes.json", polytopes_files()),
    "glb_colliders": ("parts.glb", glb_collider_files()),
    "obj_parts": ("parts.obj", st.lists(st.one_of(obj_line, st.sampled_from(["o a", "g", "o", "g b c"])),
                                        max_size=30).map(lambda ls: "\n".join(ls).encode())),
}


@pytest.mark.parametrize("family", sorted(PARTS_GRAMMARS))
def test_hostile_parts_files(family, tmp_path, guarded):
    name, files = PARTS_GRAMMARS[family]

    @settings(FUZZ, max_examples=PARTS_EXAMPLES)
    @given(files)
    def run(data):
        judge_parts(tmp_path, name, data, "parts-grammar-" + family)

    run()
    assert OUTCOMES["parts-grammar-" + family]["error"] > 0
