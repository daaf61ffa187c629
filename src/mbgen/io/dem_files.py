"""The files named DEM codes read as they are, written from body-frame grains (`mbgen.io.export`).

Each writer follows the layout its code documents; the comment above it says where that layout
comes from. Lengths are in the export's units, masses in kg, inertias in kg·units², every particle
in its body frame (origin at the centre of mass, principal axes, ascending moments), so a
particle's inertia tensor there is diagonal.
"""

from __future__ import annotations

import csv
import io
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

__all__ = [
    "quaternion_wxyz",
    "write_comflusom",
    "write_grain_table",
    "write_liggghts",
    "write_lsdem_grain",
    "write_lsdem_index",
    "write_size_distribution",
    "write_yade",
]


def _num(v) -> str:
    return repr(float(v))


def _nums(values) -> str:
    return " ".join(_num(v) for v in np.ravel(values))


def quaternion_wxyz(rotation: np.ndarray) -> np.ndarray:
    """(w, x, y, z) of a rotation matrix (scipy's order is x, y, z, w)."""
    x, y, z, w = Rotation.from_matrix(rotation).as_quat()
    return np.array([w, x, y, z])


def _diameter(volume: float) -> float:
    return (6.0 * volume / np.pi) ** (1.0 / 3.0)


# --- tables ---------------------------------------------------------------------------------


def write_grain_table(path: Path, grains, *, units: str, kg: float) -> str:
    """``grains.csv``: per grain its volume, mass, equivalent diameter, placement and principal inertia."""
    u = units
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["name", "file_stem", f"volume_{u}3", "mass_kg", f"equivalent_diameter_{u}",
                    f"x_{u}", f"y_{u}", f"z_{u}", "qw", "qx", "qy", "qz",
                    f"I1_kg_{u}2", f"I2_kg_{u}2", f"I3_kg_{u}2"])
        for g in grains:
            w.writerow([g.name, g.stem, _num(g.volume), _num(g.volume * kg), _num(_diameter(g.volume)),
                        *map(_num, g.centre), *map(_num, quaternion_wxyz(g.rotation)), *map(_num, g.moments * kg)])
    return Path(path).name


def write_size_distribution(path: Path, grains, *, units: str, kg: float, bins: int) -> str:
    """``size_distribution.csv``: geometric bins of equivalent diameter with count, mass, mass
    fraction and cumulative mass fraction passing (finer than the bin's upper bound)."""
    if bins < 1:
        raise ValueError(f"export size_bins must be >= 1, got {bins}")
    d = np.array([_diameter(g.volume) for g in grains])
    m = np.array([g.volume * kg for g in grains])
    lo, hi = float(d.min()), float(d.max())
    # a hair beyond the extremes, so the largest grain falls inside the last bin
    edges = np.geomspace(lo * (1 - 1e-9), hi * (1 + 1e-9), bins + 1) if hi > lo else np.array([lo * (1 - 1e-9), hi * (1 + 1e-9)])
    which = np.clip(np.searchsorted(edges, d, side="right") - 1, 0, len(edges) - 2)
    total = m.sum()
    passing = 0.0
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow([f"d_min_{units}", f"d_max_{units}", "count", "mass_kg", "mass_fraction", "passing_mass_fraction"])
        for b in range(len(edges) - 1):
            sel = which == b
            frac = float(m[sel].sum() / total)
            passing += frac
            w.writerow([_num(edges[b]), _num(edges[b + 1]), int(sel.sum()), _num(m[sel].sum()), _num(frac), _num(min(passing, 1.0))])
    return Path(path).name


# --- LIGGGHTS -------------------------------------------------------------------------------


def _primes_above(start: int, count: int) -> list[int]:
    """The first `count` primes above `start`: the LIGGGHTS docs ask for seeds that are primes > 10000."""
    out, n = [], start + 1
    while len(out) < count:
        if n > 1 and all(n % p for p in range(2, int(n**0.5) + 1)):
            out.append(n)
        n += 1
    return out


def write_liggghts(path: Path, clumps, *, units: str, density: float, kg: float, atom_type: int, ntry: int) -> str:
    """``liggghts_templates.in``: multisphere templates and the discrete distribution over them.

    Layout (LIGGGHTS-PUBLIC doc/fix_particletemplate_multisphere and
    doc/fix_particledistribution_discrete, and src/fix_template_multisphere.cpp, which parses it)::

        fix ID group particletemplate/multisphere seed atom_type T density constant RHO &
            nspheres N ntry M spheres x1 y1 z1 r1 ... type MT mass M inertia_tensor Ixx Ixy Ixz Iyy Iyz Izz use_density
        fix ID group particledistribution/discrete seed NTEMPLATES ID1 FRACTION1 ID2 FRACTION2 ...

    ``use_density`` makes LIGGGHTS take the given mass and inertia and derive the volume as
    mass/density (so the grain's volume, not the union's); the spheres must then be about the
    centre of mass, which the body frame is. Multisphere ``type`` values are 1..n, consecutive, as
    the code checks. A clump of one sphere is written as ``particletemplate/sphere`` (multisphere
    templates refuse nspheres < 2). Fractions are mass fractions (the distribution's input), each
    grain's mass over the total, so inserted grains follow the exported set by number.
    """
    if units != "m":
        note = f"# WARNING: lengths are in {units}, masses in kg: LIGGGHTS needs one consistent unit system (export.units=m for SI)\n"
    else:
        note = ""
    seeds = _primes_above(10000, len(clumps) + 1)
    buf = io.StringIO()
    buf.write(f"# mbgen LIGGGHTS templates: {len(clumps)} grains; lengths in {units}, mass in kg, density {_num(density)} kg/m^3\n")
    buf.write("# spheres and inertia in each grain's body frame (origin at the centre of mass, principal axes)\n")
    buf.write("# needs 'fix ms all multisphere' (and atom_style sphere) before insertion; insert with e.g.\n")
    buf.write("#   fix ins all insert/pack seed 10007 distributiontemplate pdd1 ... (see the LIGGGHTS docs)\n")
    buf.write(note)
    ids, masses, ms_type = [], [], 0
    for n, (g, centres, radii) in enumerate(clumps):
        fid = f"pts{n + 1}"
        ids.append(fid)
        masses.append(g.volume * kg)
        buf.write(f"# grain '{g.stem}': {len(radii)} spheres, volume {_num(g.volume)}\n")
        if len(radii) == 1:
            buf.write(f"fix {fid} all particletemplate/sphere {seeds[n]} atom_type {atom_type} density constant {_num(density)} "
                      f"radius constant {float(radii[0])!r}\n")
            continue
        ms_type += 1
        I1, I2, I3 = g.moments * kg
        buf.write(f"fix {fid} all particletemplate/multisphere {seeds[n]} atom_type {atom_type} density constant {_num(density)} &\n")
        buf.write(f"  nspheres {len(radii)} ntry {int(ntry)} spheres &\n")
        for c, r in zip(centres, radii):
            buf.write(f"  {_nums(c)} {float(r)!r} &\n")
        buf.write(f"  type {ms_type} mass {_num(g.volume * kg)} inertia_tensor {_num(I1)} 0.0 0.0 {_num(I2)} 0.0 {_num(I3)} use_density\n")
    total = float(np.sum(masses))
    buf.write(f"fix pdd1 all particledistribution/discrete {seeds[-1]} {len(ids)} &\n")
    buf.write(" &\n".join(f"  {fid} {_num(m / total)}" for fid, m in zip(ids, masses)) + "\n")
    Path(path).write_text(buf.getvalue())
    return Path(path).name


# --- YADE -----------------------------------------------------------------------------------


def write_yade(path: Path, clumps, *, units: str, density: float, kg: float, discretization: int) -> str:
    """``yade_clumps.py``: the clumps as data and ``add_grain`` / ``add_all`` to put them in O.bodies.

    Follows YADE's user manual (clumps) and BodyContainer.appendClumped: ``O.bodies.appendClumped
    (list of sphere bodies, discretization=N)`` returns (clump id, member ids); with
    discretization > 0 YADE grids the union rather than summing overlapping spheres. The clump's
    mass and principal inertia are then set to the grain's (``state.mass``, ``state.inertia``):
    YADE's clump axes are the union's principal axes, which the clump's inertia bound keeps close
    to the grain's, and both are ascending.
    """
    lines = [
        f'"""mbgen YADE clumps: {len(clumps)} grains; lengths in {units}, mass in kg, inertia in kg*{units}^2.',
        "",
        "Spheres are in each grain's body frame (origin at the centre of mass, principal axes).",
        "Run inside YADE (O, sphere and Vector3 are YADE's): `yade yade_clumps.py` puts every grain in a row;",
        "or exec this file in your own script and call add_grain(i, position, material).",
        '"""',
        "",
        f"UNITS = {units!r}",
        f"DENSITY = {float(density)!r}  # kg/m^3",
        f"DISCRETIZATION = {int(discretization)}",
        "GRAINS = [",
    ]
    for g, centres, radii in clumps:
        spheres = ", ".join(f"(({_num(c[0])}, {_num(c[1])}, {_num(c[2])}), {float(r)!r})" for c, r in zip(centres, radii))
        I1, I2, I3 = g.moments * kg
        lines.append(f"    {{'name': {g.name!r}, 'volume': {_num(g.volume)}, 'mass': {_num(g.volume * kg)}, "
                     f"'inertia': ({_num(I1)}, {_num(I2)}, {_num(I3)}), 'radius': {float(np.max(np.linalg.norm(centres, axis=1) + radii))!r}, "
                     f"'spheres': [{spheres}]}},")
    lines += [
        "]",
        "",
        "",
        "def add_grain(i, position=(0.0, 0.0, 0.0), material=-1):",
        '    """Append grain i at `position` (its centre of mass); returns the clump\'s (or sphere\'s) body id."""',
        "    g = GRAINS[i]",
        "    at = Vector3(*position)",
        "    members = [sphere(at + Vector3(*c), r, material=material) for c, r in g['spheres']]",
        "    if len(members) == 1:",
        "        body_id = O.bodies.append(members[0])",
        "    else:",
        "        body_id, _ = O.bodies.appendClumped(members, discretization=DISCRETIZATION)",
        "    state = O.bodies[body_id].state",
        "    state.mass = g['mass']",
        "    state.inertia = Vector3(*g['inertia'])",
        "    return body_id",
        "",
        "",
        "def add_all(gap=0.1, material=-1):",
        '    """Every grain once, in a row along x, `gap` times the largest bounding radius apart; their ids."""',
        "    step = (2.0 + gap) * max(g['radius'] for g in GRAINS)",
        "    return [add_grain(i, (i * step, 0.0, 0.0), material) for i in range(len(GRAINS))]",
        "",
        "",
        "if __name__ == '__main__':",
        "    add_all()",
        "",
    ]
    Path(path).write_text("\n".join(lines))
    return Path(path).name


# --- LS-DEM ---------------------------------------------------------------------------------


def write_lsdem_grain(path: Path, *, mass, moments, phi, origin, spacing, points, contact) -> str:
    """One ``grainproperty<i>.dat`` in the line order LS-DEM's generateGrainsFromFiles reads.

    readInputFile.h (LS-DEM): mass; moment of inertia; cmLset (the centre of mass in level-set grid
    coordinates); npoints; the points, all on one line; bounding-box radius; level-set dimensions;
    the level-set values, all on one line, x fastest (LS-DEM's Levelset index is
    (z·ydim + y)·xdim + x); kn; ks; mu. That reader is written for 2-D; in 3-D each vector has three
    components and the inertia is the three principal moments. The reader takes no comment
    lines, so units and spacing are in ``lsdem_grid.csv`` and ``export.json``.
    """
    phi = np.asarray(phi, dtype=float)
    cm_grid = (np.zeros(3) - np.asarray(origin, float)) / float(spacing)  # the body origin is the centre of mass
    kn, ks, mu = contact
    out = [
        _num(mass),
        _nums(moments),
        _nums(cm_grid),
        str(len(points)),
        _nums(points),
        _num(np.max(np.linalg.norm(points, axis=1))),
        " ".join(str(int(n)) for n in phi.shape),
        _nums(phi.ravel(order="F")),
        _num(kn), _num(ks), _num(mu),
    ]
    Path(path).write_text("\n".join(out) + "\n")
    return Path(path).name


def write_lsdem_index(folder: Path, rows: list[dict], *, units: str) -> list[str]:
    """``morphologyIDs.dat`` (count, then one id per line, as generateGrainsFromFiles reads it)
    and ``lsdem_grid.csv`` (per id: name, grid spacing, origin, shape, units)."""
    folder = Path(folder)
    (folder / "morphologyIDs.dat").write_text(f"{len(rows)}\n" + "".join(f"{r['id']}\n" for r in rows))
    with open(folder / "lsdem_grid.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["morphology_id", "name", f"spacing_{units}", f"origin_x_{units}", f"origin_y_{units}",
                    f"origin_z_{units}", "nx", "ny", "nz"])
        for r in rows:
            w.writerow([r["id"], r["name"], _num(r["spacing"]), *map(_num, r["origin"]), *r["shape"]])
    return ["morphologyIDs.dat", "lsdem_grid.csv"]


# --- ComFluSoM ------------------------------------------------------------------------------


def write_comflusom(path: Path, grains, *, units: str, density: float) -> str:
    """``comflusom_grains.h``: ``mbgen_grains::add_grain(dem, i, tag, dis, rho, at)`` per grain.

    ComFluSoM's ``DEM::AddMetaball(int tag, double dis, vector<Vector3d>& metaP, VectorXd& metaK,
    double rho)`` (peizhang-cn/ComFluSoM, Library/DEM/DEM.h and DEM_AddParticle) makes the particle
    from the control points where they are; ``add_grain`` shifts them by ``at`` so the grain's
    centre of mass lands there. Templated on the DEM type so the header needs only Eigen's
    ``Vector3d`` / ``VectorXd``, which ComFluSoM's HEADER.h brings in.
    """
    out = io.StringIO()
    out.write(f"// mbgen metaball grains for ComFluSoM: {len(grains)} grains, lengths in {units}\n")
    out.write("// metaP in each grain's body frame (origin at the centre of mass, principal axes of inertia);\n")
    out.write("// field f(x) = sum_i metaK_i / |x - metaP_i|^2, solid f >= 1 (metaK in length^2).\n")
    out.write(f"// mbgen's density was {_num(density)} kg/m^3; pass rho in your simulation's units.\n")
    out.write("// Use: #include <DEM.h> (ComFluSoM) then #include \"comflusom_grains.h\";\n")
    out.write("//      mbgen_grains::add_grain(dem, i, tag, dis, rho, Vector3d(x, y, z));\n")
    out.write("#pragma once\n#include <cstddef>\n#include <vector>\n\nnamespace mbgen_grains {\n\n")
    out.write(f"constexpr std::size_t count = {len(grains)};\n\n")
    out.write("template <class DEMT>\n")
    out.write("inline void add_grain(DEMT& dem, std::size_t i, int tag, double dis, double rho, const Vector3d& at)\n{\n")
    out.write("    std::vector<Vector3d> metaP;\n    VectorXd metaK;\n    switch (i) {\n")
    for n, g in enumerate(grains):
        p, k = np.asarray(g.body.centers, float), np.asarray(g.body.k, float)
        out.write(f"    case {n}:  // {g.stem}, volume {_num(g.volume)}\n")
        out.write("        metaP = {" + ", ".join(f"Vector3d({_num(a)}, {_num(b)}, {_num(c)})" for a, b, c in p) + "};\n")
        out.write(f"        metaK.resize({len(k)});\n")
        out.write("".join(f"        metaK({j}) = {float(v)!r};\n" for j, v in enumerate(k)))
        out.write("        break;\n")
    out.write("    default:\n        return;\n    }\n")
    out.write("    for (auto& q : metaP) q = q + at;\n")
    out.write("    dem.AddMetaball(tag, dis, metaP, metaK, rho);\n}\n\n}  // namespace mbgen_grains\n")
    Path(path).write_text(out.getvalue())
    return Path(path).name
