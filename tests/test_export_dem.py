"""The DEM-code files, read the way each code reads them.

LIGGGHTS: a tokenizer of the input script (``#`` comments, ``&`` continuations, words split on
blanks) and the argument order of fix particletemplate/multisphere, particletemplate/sphere and
particledistribution/discrete as the LIGGGHTS-PUBLIC docs (and fix_template_multisphere.cpp) give
them. YADE: ``ast.parse`` and ``exec`` against stand-ins for ``O``, ``sphere`` and ``Vector3``
with YADE's signatures. LS-DEM: the line order of its generateGrainsFromFiles. ComFluSoM: the
header compiled with g++ against stand-ins with the signature of ``DEM::AddMetaball``.
"""

from __future__ import annotations

import ast
import csv
import shutil
import subprocess

import numpy as np
import pytest
from scipy.interpolate import RegularGridInterpolator

from mbgen.io.export import export_avatars, read_metaball_file

from export_helpers import three_avatars


@pytest.fixture(scope="module")
def avatars():
    return three_avatars()


def _grains(folder):
    with open(folder / "grains.csv", newline="") as fh:
        return list(csv.DictReader(fh))


# --- LIGGGHTS ---------------------------------------------------------------------------------


def _liggghts_commands(text: str) -> list[list[str]]:
    """Commands of a LIGGGHTS/LAMMPS input script: '#' to the end of a line is a comment, a line
    whose last printable character is '&' continues on the next, words are split on blanks."""
    commands, pending = [], ""
    for raw in text.splitlines():
        line = raw.split("#", 1)[0].rstrip()
        if line.endswith("&"):
            pending += line[:-1] + " "
            continue
        line = pending + line
        pending = ""
        if line.strip():
            commands.append(line.split())
    assert pending == "", "the script ends inside a continued line"
    return commands


def _is_prime(n: int) -> bool:
    return n > 1 and all(n % p for p in range(2, int(n**0.5) + 1))


def _parse_template_keywords(args: list[str], i: int) -> tuple[dict, int]:
    """The keywords fix particletemplate/sphere parses (atom_type, density, radius, ...)."""
    out = {}
    while i < len(args) and args[i] in ("atom_type", "density", "volume_limit", "radius", "relative"):
        key = args[i]
        if key in ("density", "radius"):
            assert args[i + 1] == "constant", f"{key}: only the 'constant' random style is used"
            out[key] = float(args[i + 2])
            i += 3
        else:
            out[key] = args[i + 1]
            i += 2
    return out, i


def _parse_multisphere(args: list[str]) -> dict:
    """fix ID group particletemplate/multisphere seed [keywords] nspheres N ntry M spheres x y z r ...
    [type T] [mass m] [inertia_tensor Ixx Ixy Ixz Iyy Iyz Izz] [use_volume|use_density] [fflag/tflag ...]"""
    seed = int(args[4])
    assert _is_prime(seed) and seed > 10000, "the docs ask for a prime seed > 10000"
    kw, i = _parse_template_keywords(args, 5)
    assert args[i] == "nspheres", "expecting argument 'nspheres'"
    n = int(args[i + 1])
    assert n >= 2, "illegal number of spheres"
    assert args[i + 2] == "ntry", "need 'ntry' to be defined"
    ntry = int(args[i + 3])
    assert ntry >= 1000, "ntry is too low"
    assert args[i + 4] == "spheres", "need to define spheres for the template"
    assert args[i + 5] != "file"
    values = np.array(args[i + 5 : i + 5 + 4 * n], dtype=float).reshape(n, 4)
    assert np.all(values[:, 3] > 0), "radius must be > 0"
    i += 5 + 4 * n
    out = {"seed": seed, **kw, "ntry": ntry, "spheres": values}
    while i < len(args):
        key = args[i]
        if key == "type":
            out["type"] = int(args[i + 1])
            i += 2
        elif key == "mass":
            out["mass"] = float(args[i + 1])
            i += 2
        elif key == "inertia_tensor":
            out["inertia_tensor"] = np.array(args[i + 1 : i + 7], dtype=float)
            i += 7
        elif key in ("use_volume", "use_density"):
            out["use"] = key
            i += 1
        else:
            raise AssertionError(f"unknown keyword '{key}'")
    assert out.get("type", 0) >= 1, "have to provide a type >=1"
    assert ("mass" in out) == ("inertia_tensor" in out), "both 'mass' and 'inertia_tensor' or none"
    assert "mass" not in out or "use" in out, "'use_volume' or 'use_density' with 'mass'"
    return out


def test_liggghts_templates_follow_the_documented_grammar(avatars, tmp_path):
    out = export_avatars(avatars, tmp_path / "lg", format="liggghts", resolution=32, liggghts_ntry=100000)
    text = (tmp_path / "lg" / "liggghts_templates.in").read_text()
    assert "lengths in m, mass in kg" in text.splitlines()[0] and "body frame" in text
    commands = _liggghts_commands(text)
    assert all(c[0] == "fix" for c in commands)
    templates, distribution = {}, None
    for c in commands:
        fid, group, style = c[1], c[2], c[3]
        assert group == "all"
        if style == "particletemplate/multisphere":
            templates[fid] = _parse_multisphere(c)
        elif style == "particletemplate/sphere":
            assert _is_prime(int(c[4])) and int(c[4]) > 10000
            kw, i = _parse_template_keywords(c, 5)
            assert i == len(c) and kw["radius"] > 0
            templates[fid] = {"radius": kw["radius"], "density": kw["density"]}
        elif style == "particledistribution/discrete":
            distribution = c
        else:
            raise AssertionError(f"unexpected fix style {style}")
    # multisphere types are 1..n, consecutive and unique (FixTemplateMultisphere::init)
    types = sorted(t["type"] for t in templates.values() if "type" in t)
    assert types == list(range(1, len(types) + 1))
    # particledistribution/discrete seed ntemplates (id fraction) x ntemplates, nothing more
    assert distribution is not None
    ntemp = int(distribution[5])
    assert len(distribution) == 6 + 2 * ntemp and ntemp == len(avatars)
    ids, fractions = distribution[6::2], np.array(distribution[7::2], dtype=float)
    assert set(ids) == set(templates) and len(set(ids)) == len(ids)
    assert fractions.sum() == pytest.approx(1.0, abs=1e-5)  # else LIGGGHTS warns and normalises
    grains = _grains(tmp_path / "lg")
    mass = np.array([float(g["mass_kg"]) for g in grains])
    np.testing.assert_allclose(fractions, mass / mass.sum(), rtol=1e-12)
    # the sphere is a one-sphere template of its radius; the others carry the grain's mass and inertia
    assert templates[ids[0]]["radius"] == pytest.approx(2e-3, rel=0.01)
    for fid, g, rec in zip(ids[1:], grains[1:], out["avatars"][1:]):
        t = templates[fid]
        assert t["use"] == "use_density" and t["density"] == 2650.0 and t["ntry"] == 100000
        assert t["mass"] == pytest.approx(float(g["mass_kg"]), rel=1e-12)
        I = t["inertia_tensor"]  # Ixx Ixy Ixz Iyy Iyz Izz, diagonal in the body frame
        np.testing.assert_allclose(I[[0, 3, 5]], [float(g[f"I{j}_kg_m2"]) for j in (1, 2, 3)], rtol=1e-12)
        assert np.all(I[[1, 2, 4]] == 0)
        assert len(t["spheres"]) == rec["spheres"]
        # the spheres are about the centre of mass (use_density takes them as they are)
        assert np.linalg.norm(t["spheres"][:, :3].mean(0)) < float(g["equivalent_diameter_m"]) / 2


# --- YADE -------------------------------------------------------------------------------------


class _Vector3(tuple):
    def __new__(cls, *xyz):
        assert len(xyz) == 3
        return super().__new__(cls, (float(v) for v in xyz))

    def __add__(self, other):
        return _Vector3(*(a + b for a, b in zip(self, other)))


class _State:
    mass = None
    inertia = None


class _Body:
    def __init__(self, kind, **kw):
        self.kind, self.state, self.data = kind, _State(), kw


class _Bodies(list):
    def append(self, body):
        super().append(body)
        return len(self) - 1

    def appendClumped(self, members, discretization=0):
        assert all(m.kind == "sphere" for m in members) and len(members) >= 2 and discretization > 0
        ids = [self.append(m) for m in members]
        clump = _Body("clump", members=ids, discretization=discretization)
        return self.append(clump), ids


class _Omega:
    def __init__(self):
        self.bodies = _Bodies()


def _sphere(center, radius, dynamic=None, fixed=False, wire=False, color=None, highlight=False, material=-1, mask=1):
    """yade.utils.sphere's signature."""
    assert radius > 0
    return _Body("sphere", center=_Vector3(*center), radius=float(radius), material=material)


def test_yade_script_runs_against_yade_api(avatars, tmp_path):
    out = export_avatars(avatars, tmp_path / "yd", format="yade", resolution=32, yade_discretization=20)
    source = (tmp_path / "yd" / "yade_clumps.py").read_text()
    tree = ast.parse(source)
    called = {n.func.attr for n in ast.walk(tree) if isinstance(n, ast.Call) and isinstance(n.func, ast.Attribute)}
    assert "appendClumped" in called
    O = _Omega()
    scope = {"__name__": "__main__", "O": O, "sphere": _sphere, "Vector3": _Vector3}
    exec(compile(tree, "yade_clumps.py", "exec"), scope)
    assert scope["UNITS"] == "m" and scope["DISCRETIZATION"] == 20
    grains = _grains(tmp_path / "yd")
    clumps = [b for b in O.bodies if b.kind == "clump"]
    assert len(clumps) == 2  # the sphere is one body of its own, the two blobs are clumps
    standalone = [b for b in O.bodies if b.kind == "sphere" and b.state.mass is not None]
    assert len(standalone) == 1 and standalone[0].data["radius"] == pytest.approx(2e-3, rel=0.01)
    for body, g, rec in zip([standalone[0], *clumps], grains, out["avatars"]):
        assert body.state.mass == pytest.approx(float(g["mass_kg"]), rel=1e-12)
        np.testing.assert_allclose(body.state.inertia, [float(g[f"I{j}_kg_m2"]) for j in (1, 2, 3)], rtol=1e-12)
    for clump, rec in zip(clumps, out["avatars"][1:]):
        assert len(clump.data["members"]) == rec["spheres"]
    # add_grain places the centre of mass where asked
    i = scope["add_grain"](1, position=(1.0, 2.0, 3.0))
    members = [O.bodies[j] for j in O.bodies[i].data["members"]]
    first = scope["GRAINS"][1]["spheres"][0]
    np.testing.assert_allclose(members[0].data["center"], np.add(first[0], (1.0, 2.0, 3.0)))


# --- LS-DEM -----------------------------------------------------------------------------------


def _read_lsdem_grain(path):
    """generateGrainsFromFiles' order: mass; inertia; cmLset; npoints; points; bbox radius;
    lset dims; lset values (x fastest); kn; ks; mu."""
    lines = path.read_text().splitlines()
    assert len(lines) == 11
    mass = float(lines[0])
    inertia = np.array(lines[1].split(), dtype=float)
    cm = np.array(lines[2].split(), dtype=float)
    npoints = int(lines[3])
    points = np.array(lines[4].split(), dtype=float).reshape(npoints, 3)
    bbox = float(lines[5])
    dims = [int(v) for v in lines[6].split()]
    lset = np.array(lines[7].split(), dtype=float)
    assert len(lset) == np.prod(dims)
    lset = lset.reshape(dims, order="F")  # index (z*ydim + y)*xdim + x
    kn, ks, mu = (float(v) for v in lines[8:11])
    return mass, inertia, cm, points, bbox, lset, (kn, ks, mu)


def test_lsdem_grain_files_in_the_reader_layout(avatars, tmp_path):
    export_avatars(avatars, tmp_path / "ls", format="lsdem", resolution=32, lsdem_cells=24, lsdem_points=300,
                   lsdem_contact=(1e4, 9e3, 0.5))
    folder = tmp_path / "ls"
    ids = (folder / "morphologyIDs.dat").read_text().split()
    assert int(ids[0]) == 3 and ids[1:] == ["0", "1", "2"]
    with open(folder / "lsdem_grid.csv", newline="") as fh:
        grid = list(csv.DictReader(fh))
    for g, gr in zip(_grains(folder), grid):
        mass, inertia, cm, points, bbox, lset, contact = _read_lsdem_grain(folder / f"grainproperty{gr['morphology_id']}.dat")
        assert mass == pytest.approx(float(g["mass_kg"]), rel=1e-12)
        np.testing.assert_allclose(inertia, [float(g[f"I{j}_kg_m2"]) for j in (1, 2, 3)], rtol=1e-12)
        assert contact == (1e4, 9e3, 0.5) and len(points) == 300
        h = float(gr["spacing_m"])
        origin = np.array([float(gr[f"origin_{a}_m"]) for a in "xyz"])
        np.testing.assert_allclose(origin + h * cm, 0.0, atol=1e-12)  # cmLset is the body origin
        axes = [h * (np.arange(n) - cm[d]) for d, n in enumerate(lset.shape)]  # about the centre of mass
        phi = RegularGridInterpolator(axes, lset)
        assert np.abs(phi(points)).max() < 0.5 * h  # the surface nodes lie on the zero level
        assert phi(np.zeros((1, 3)))[0] < 0  # the centre of mass is inside
        assert bbox == pytest.approx(np.linalg.norm(points, axis=1).max())


# --- ComFluSoM --------------------------------------------------------------------------------

_STUB = r"""
#include <cstdio>
#include <vector>
struct Vector3d {
    double v[3];
    Vector3d(double x = 0, double y = 0, double z = 0) : v{x, y, z} {}
    double operator()(int i) const { return v[i]; }
};
inline Vector3d operator+(const Vector3d& a, const Vector3d& b) { return Vector3d(a.v[0] + b.v[0], a.v[1] + b.v[1], a.v[2] + b.v[2]); }
struct VectorXd {
    std::vector<double> v;
    void resize(std::size_t n) { v.assign(n, 0.0); }
    double& operator()(std::size_t i) { return v.at(i); }
    std::size_t size() const { return v.size(); }
};
using std::vector;
struct DEM {  // the signature of ComFluSoM's DEM::AddMetaball
    void AddMetaball(int tag, double dis, vector<Vector3d>& metaP, VectorXd& metaK, double rho) {
        std::printf("particle %d %.17g %.17g %zu\n", tag, dis, rho, metaK.size());
        for (std::size_t i = 0; i < metaK.size(); ++i)
            std::printf("%.17g %.17g %.17g %.17g\n", metaP[i](0), metaP[i](1), metaP[i](2), metaK(i));
    }
};
#include "comflusom_grains.h"
int main() {
    DEM dem;
    for (std::size_t i = 0; i < mbgen_grains::count; ++i)
        mbgen_grains::add_grain(dem, i, -1 - (int) i, 0.1, 2650.0, Vector3d(1.0, 0.0, 0.0));
    return 0;
}
"""


@pytest.mark.skipif(shutil.which("g++") is None, reason="g++ is not installed; the ComFluSoM header is not compiled")
def test_comflusom_header_compiles_and_passes_the_control_points(avatars, tmp_path):
    export_avatars(avatars, tmp_path / "cf", format="comflusom", resolution=24)
    export_avatars(avatars, tmp_path / "mb", format="metaball", resolution=24)
    (tmp_path / "cf" / "main.cpp").write_text(_STUB)
    subprocess.run(["g++", "-std=c++17", "-Wall", "-Werror", "-o", str(tmp_path / "cf" / "a.out"),
                    str(tmp_path / "cf" / "main.cpp")], check=True, cwd=tmp_path / "cf")
    lines = subprocess.run([str(tmp_path / "cf" / "a.out")], check=True, capture_output=True, text=True).stdout.splitlines()
    reference = read_metaball_file(tmp_path / "mb" / "metaballs.txt")
    pos = 0
    for i, ref in enumerate(reference):
        head = lines[pos].split()
        assert head[0] == "particle" and int(head[1]) == -1 - i and int(head[4]) == len(ref["metaK"])
        assert float(head[2]) == 0.1 and float(head[3]) == 2650.0
        rows = np.array([ln.split() for ln in lines[pos + 1 : pos + 1 + len(ref["metaK"])]], dtype=float)
        np.testing.assert_allclose(rows[:, :3], ref["metaP"] + [1.0, 0.0, 0.0], rtol=0, atol=1e-15)
        np.testing.assert_allclose(rows[:, 3], ref["metaK"], rtol=1e-15)
        pos += 1 + len(ref["metaK"])
    assert pos == len(lines)


def test_mbgen_export_stage_writes_liggghts_and_yade_that_parse(avatars, tmp_path):
    from mbgen.config import AppConfig
    from mbgen.pipeline import run_stage, write_manifest

    (tmp_path / "serialize").mkdir()
    avatars.save(tmp_path / "serialize" / "avatars.npz")
    write_manifest(tmp_path, "serialize")
    cfg = AppConfig(progress=False)
    cfg.export.which = "parents"
    cfg.export.format = ["liggghts", "yade"]
    cfg.export.resolution = 24
    cfg.export.liggghts.ntry = 10000
    metrics = run_stage(cfg, tmp_path, "export")
    assert metrics["parents/liggghts/clumps_out_of_bounds"] == 0.0
    folder = tmp_path / "export" / "parents"
    commands = _liggghts_commands((folder / "liggghts" / "liggghts_templates.in").read_text())
    templates = [_parse_multisphere(c) for c in commands if c[3] == "particletemplate/multisphere"]
    assert [t["type"] for t in templates] == [1, 2] and all(t["ntry"] == 10000 for t in templates)
    assert [c[3] for c in commands].count("particledistribution/discrete") == 1
    O = _Omega()
    exec(compile(ast.parse((folder / "yade" / "yade_clumps.py").read_text()), "yade_clumps.py", "exec"),
         {"__name__": "__main__", "O": O, "sphere": _sphere, "Vector3": _Vector3})
    assert sum(b.kind == "clump" for b in O.bodies) == 2
