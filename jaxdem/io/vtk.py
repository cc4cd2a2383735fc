"""VTK output for ParaView: balls, walls, contacts (force chains) and bonds as .pvd time series.

Each frame is four unstructured-grid files (.vtu) in the output folder, and each kind has
a ParaView collection (.pvd) listing its frames with their simulated time (s), rewritten
whole (atomically) after every frame, so a run's output can be opened while it runs:

* balls.pvd: one vertex per ball; point data radius (m), velocity (m/s), spin (rad/s),
  force (N), group (0 grain, 1 grid), wet (1 where the ball holds a liquid bridge), wet_bridges
  (their number), id. In ParaView: Glyph, glyph type Sphere, scale array radius, factor 2.
* walls.pvd: planes as quads, cylinders as a ring of quads; cell data kind (0 plane,
  1 cylinder), wall (index within its kind), force (N, by the balls on the wall), stress
  (Pa, normal stress on the wall, tension +).
* contacts.pvd: one line per active ball-ball contact between the two centres (the force
  chains); cell data normal_force (N, compression +), shear_force (N, magnitude), force
  (N, on the second ball), overlap (m), interaction (index into the scene's interactions),
  moisture (0 dry, 1 ruptured, 2 wet). In ParaView: Tube, or colour lines by normal_force.
* bonds.pvd: one line per intact bond (the grid), the same cell data (interaction: index
  into the scene's bond interactions).

Point coordinates are every ball centre in every file, so the contact and bond lines index
the balls by their id. Written with meshio, which reads the files back (the tests compare
them with the System); pyevtk writes VTK too but cannot read it, and meshio is a pure-
Python package on PyPI that ParaView's own VTU reader understands.
"""
from __future__ import annotations

import os
import re
import xml.etree.ElementTree as ET
from functools import lru_cache

import jax
import numpy as np

from jaxdem.io.writers import Writer

KINDS = ("balls", "walls", "contacts", "bonds")
CYLINDER_SEGMENTS = 48
_FRAME = re.compile(r"_(\d+)\.vtu$")


@lru_cache(maxsize=None)
def _forces(scene):
    from jaxdem.dynamics.forces import contact_forces
    return jax.jit(lambda s: contact_forces(scene, s))


def _perp(n):
    a = np.array([1.0, 0, 0]) if abs(n[0]) < 0.9 else np.array([0, 1.0, 0])
    u = np.cross(n, a)
    u /= np.linalg.norm(u)
    return u, np.cross(n, u)


def wall_surfaces(walls, segments=CYLINDER_SEGMENTS):
    """(points (V,3), quads (Q,4), cell data dict) of the walls of one system."""
    pts, quads, kind, idx, force, stress = [], [], [], [], [], []
    a = {k: np.asarray(getattr(walls, k)) for k in (
        "point", "normal", "axis_u", "axis_v", "half_u", "half_v", "center", "axis",
        "radius", "half_height", "plane_force", "cyl_force")}
    p_stress, c_stress = np.asarray(walls.plane_stress()), np.asarray(walls.cylinder_stress())
    for k in range(a["point"].shape[0]):
        u, v = a["axis_u"][k] * a["half_u"][k], a["axis_v"][k] * a["half_v"][k]
        c = a["point"][k]
        base = sum(len(p) for p in pts)
        pts.append(np.stack([c - u - v, c + u - v, c + u + v, c - u + v]))
        quads.append(base + np.arange(4)[None])
        kind.append(0), idx.append(k), force.append(a["plane_force"][k]), stress.append(p_stress[k])
    ang = np.linspace(0.0, 2 * np.pi, segments, endpoint=False)
    for k in range(a["center"].shape[0]):
        ax, r, h = a["axis"][k], a["radius"][k], a["half_height"][k]
        u, v = _perp(ax)
        ring = r * (np.cos(ang)[:, None] * u + np.sin(ang)[:, None] * v)
        base = sum(len(p) for p in pts)
        pts.append(np.concatenate([a["center"][k] - h * ax + ring, a["center"][k] + h * ax + ring]))
        s = np.arange(segments)
        quads.append(base + np.stack([s, (s + 1) % segments, segments + (s + 1) % segments,
                                      segments + s], 1))
        n = segments
        kind += [1] * n
        idx += [k] * n
        force += [a["cyl_force"][k]] * n
        stress += [c_stress[k]] * n
    points = np.concatenate(pts) if pts else np.zeros((0, 3))
    cells = np.concatenate(quads).astype(np.int64) if quads else np.zeros((0, 4), np.int64)
    data = dict(kind=np.asarray(kind, np.int32), wall=np.asarray(idx, np.int32),
                force=np.asarray(force, float).reshape(-1, 3), stress=np.asarray(stress, float))
    return points, cells, data


def _lines(x, c, extra):
    """Active slots of one ContactForces as (lines (L,2), cell data)."""
    ok = np.asarray(c.valid)
    i, j = np.asarray(c.i)[ok], np.asarray(c.j)[ok]
    f = np.asarray(c.force)[ok]
    d = x[j] - x[i]
    n = d / np.maximum(np.linalg.norm(d, axis=-1, keepdims=True), 1e-300)
    fn = np.sum(f * n, -1)             # force on the second ball along i -> j: compression +
    fs = np.linalg.norm(f - fn[:, None] * n, axis=-1)
    data = dict(normal_force=fn, shear_force=fs, force=f, overlap=np.asarray(c.overlap)[ok])
    data.update({k: np.asarray(v)[ok] for k, v in extra.items()})
    return np.stack([i, j], 1).astype(np.int64), data


def _concat(parts, keys):
    lines = np.concatenate([p[0] for p in parts]) if parts else np.zeros((0, 2), np.int64)
    data = {}
    for k in keys:
        vals = [p[1][k] for p in parts]
        data[k] = np.concatenate(vals) if vals else np.zeros((0,))
    return lines, data


def frame_data(scene, system):
    """The datasets of one (unbatched) system: dict kind -> (points, cells, point data,
    cell data), cells as (meshio cell type, connectivity); walls only where there are walls,
    bonds only in a scene with bond interactions."""
    from jaxdem.contacts.hill import WET
    b = system.bodies
    x = np.asarray(b.position)
    n = x.shape[0]
    forces = _forces(scene)(system)
    contacts, bonds = [], []
    wet_count = np.zeros(n, np.int32)
    for k, inter in enumerate(scene.interactions):
        c, plist = forces[inter.name], system.pairs[inter.name]
        moist = np.asarray(plist.history.moisture)
        contacts.append(_lines(x, c, dict(interaction=np.full(moist.shape, k, np.int32),
                                          moisture=moist.astype(np.int32))))
        idx = np.asarray(plist.idx)
        wet = (moist == WET) & (idx[0] < n) & (idx[1] < n)
        np.add.at(wet_count, idx[0][wet], 1)
        np.add.at(wet_count, idx[1][wet], 1)
    for k, inter in enumerate(scene.bonds):
        c = forces[inter.name]
        size = np.asarray(c.valid).shape
        bonds.append(_lines(x, c, dict(interaction=np.full(size, k, np.int32))))
    keys = ("normal_force", "shear_force", "force", "overlap", "interaction")
    balls = dict(radius=np.asarray(b.radius), velocity=np.asarray(b.velocity),
                 spin=np.asarray(b.omega), force=np.asarray(b.force),
                 group=np.asarray(b.group).astype(np.int32), wet=(wet_count > 0).astype(np.int32),
                 wet_bridges=wet_count, id=np.arange(n, dtype=np.int32))
    wp, wq, wd = wall_surfaces(system.walls)
    cl, cd = _concat(contacts, keys + ("moisture",))
    bl, bd = _concat(bonds, keys)
    cd["interaction"], cd["moisture"] = cd["interaction"].astype(np.int32), cd["moisture"].astype(np.int32)
    bd["interaction"] = bd["interaction"].astype(np.int32)
    for d in (cd, bd):
        d["force"] = d["force"].reshape(-1, 3)
    out = dict(balls=(x, ("vertex", np.arange(n, dtype=np.int64)[:, None]), balls, {}))
    if len(wq):
        out["walls"] = (wp, ("quad", wq), {}, wd)
    out["contacts"] = (x, ("line", cl), {}, cd)
    if scene.bonds:
        out["bonds"] = (x, ("line", bl), {}, bd)
    return out


def write_vtu(path, points, cells, point_data, cell_data):
    """One .vtu file (atomically: a reader never sees half of it)."""
    import meshio
    kind, conn = cells
    tmp = path + ".tmp.vtu"
    if len(conn):
        mesh = meshio.Mesh(np.asarray(points, float), [(kind, conn)], point_data=point_data or None,
                           cell_data={k: [v] for k, v in cell_data.items()})
        meshio.write(tmp, mesh, file_format="vtu")
    else:
        _write_empty_vtu(tmp, points, cell_data)
    os.replace(tmp, path)


def _write_empty_vtu(path, points, cell_data):
    """A .vtu without cells (no contact yet): meshio cannot write one, VTK reads it; the
    cell arrays are there, empty, so a ParaView pipeline finds them in every frame."""
    pts = " ".join(repr(float(v)) for v in np.asarray(points, float).ravel())
    arrays = "".join(
        f'<DataArray type="{"Int32" if np.asarray(v).dtype.kind in "iu" else "Float64"}" '
        f'Name="{k}" NumberOfComponents="{np.asarray(v).shape[1] if np.ndim(v) > 1 else 1}" '
        'format="ascii"> </DataArray>\n' for k, v in cell_data.items())
    with open(path, "w") as fh:
        fh.write('<?xml version="1.0"?>\n<VTKFile type="UnstructuredGrid" version="0.1" '
                 'byte_order="LittleEndian">\n<UnstructuredGrid>\n'
                 f'<Piece NumberOfPoints="{len(points)}" NumberOfCells="0">\n'
                 '<Points>\n<DataArray type="Float64" NumberOfComponents="3" format="ascii">'
                 f'{pts} </DataArray>\n</Points>\n<Cells>\n'
                 '<DataArray type="Int64" Name="connectivity" format="ascii"> </DataArray>\n'
                 '<DataArray type="Int64" Name="offsets" format="ascii"> </DataArray>\n'
                 '<DataArray type="UInt8" Name="types" format="ascii"> </DataArray>\n</Cells>\n'
                 f'<CellData>\n{arrays}</CellData>\n</Piece>\n</UnstructuredGrid>\n</VTKFile>\n')


def read_vtu(path):
    """A .vtu written here, as a meshio.Mesh (one without cells too, which meshio's reader
    refuses: its points, no cells)."""
    import meshio
    with open(path, "rb") as fh:
        empty = b'NumberOfCells="0"' in fh.read(4096)
    if empty:
        piece = ET.parse(path).getroot().find("UnstructuredGrid/Piece")
        pts = np.array(piece.find("Points/DataArray").text.split(), float).reshape(-1, 3)
        return meshio.Mesh(pts, [])
    return meshio.read(path, file_format="vtu")


def read_pvd(path):
    """[(time, file)] of a .pvd collection ([] if there is none)."""
    if not os.path.exists(path):
        return []
    root = ET.parse(path).getroot()
    return [(float(d.get("timestep")), d.get("file")) for d in root.iter("DataSet")]


def write_pvd(path, entries):
    """A ParaView collection of (time, file) entries, atomically."""
    lines = ['<?xml version="1.0"?>',
             '<VTKFile type="Collection" version="0.1" byte_order="LittleEndian">',
             "  <Collection>"]
    lines += [f'    <DataSet timestep="{t!r}" group="" part="0" file="{f}"/>' for t, f in entries]
    lines += ["  </Collection>", "</VTKFile>", ""]
    tmp = path + ".tmp"
    with open(tmp, "w") as fh:
        fh.write("\n".join(lines))
    os.replace(tmp, path)


class VTKWriter(Writer):
    """Frames as .vtu files and one .pvd series per kind in `out_dir` (see the module doc).
    A series already there (a resumed run) keeps its frames before the first new one."""

    def __init__(self, out_dir, every=None, member=0, phases=True, kinds=KINDS):
        super().__init__(out_dir, every, member, phases)
        self.kinds = tuple(kinds)
        os.makedirs(out_dir, exist_ok=True)
        self.series = {}
        for k in self.kinds:
            old = read_pvd(os.path.join(out_dir, f"{k}.pvd"))
            self.series[k] = {int(_FRAME.search(f).group(1)): (t, f) for t, f in old
                              if _FRAME.search(f)}

    def frame(self, scene, system, step, time):
        data = frame_data(scene, system)
        for k in self.kinds:
            if k not in data:       # no walls or no bonds in this scene
                continue
            name = f"{k}_{step:010d}.vtu"
            write_vtu(os.path.join(self.out_dir, name), *data[k])
            # frames past this step belong to a run that did not go on (a resume)
            s = {st: e for st, e in self.series[k].items() if st < step}
            s[step] = (time, name)
            self.series[k] = s
            write_pvd(os.path.join(self.out_dir, f"{k}.pvd"), [s[st] for st in sorted(s)])
