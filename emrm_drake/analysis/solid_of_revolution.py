"""The reachable workspace of an arm whose first turning joint spins it about the z axis.

When a revolute joint about the world z axis covers a full turn and every joint before it
keeps that axis in place (the EMRM's module-1 axial joint), the tip set is a solid of
revolution: W = {R_z(phi) p}, p in the set with that joint at 0. Its cross-section C in
(r = distance from z, z) is a 2-D set, so sampling it converges where a 3-D voxel count
does not, and from C:

- the continuous volume, V = integral over C of 2 pi r dr dz, from C's cells at edge c and
  2c extrapolated to c -> 0 (Richardson: whole boundary cells bias V by O(c));
- the voxel volume at any voxel edge h, exactly to C's resolution: a voxel meets W iff C
  meets [r_min, r_max] x [z0, z1], r_min and r_max the voxel's nearest and farthest
  distances from the z axis (a summed-area table answers each voxel in O(1)).

Joint values are sampled uniformly with a share at their bounds (`bounds_fraction`): the
set's boundary is reached there (or at singular configurations, which uniform samples
reach), and a bound is a measure-zero event for uniform sampling. Doubling the samples
until the volume changes by less than `tol` is the stopping rule. Method and numbers:
docs/analysis.md, "1. Reachable workspace".
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from emrm_drake.arm.spec import as_chain
from emrm_drake.analysis.tip_sampling import reach_bound, sample_with_bounds, tip_positions_T
from emrm_drake.analysis.voxels import aitken_limit, coarsen, doubling_change

BOUNDS_FRACTION = 0.5  # per joint; more than the 3-D sampler's: long arms fill C's rim faster
CELL_SIZE = 0.0005  # m: cross-section cells, a tenth of the 5 mm voxel
TOLERANCE = 0.001  # stop when a doubling of the samples changes the volume by less
MAX_SAMPLES = 64_000_000
START_SAMPLES = 250_000
CHUNK = 1 << 18
MAX_RADIAL_CELLS = 4000  # C's grid: at most 4000 x 8000 cells (32 MB, its table 128 MB)
MAX_CELLS = 2 * MAX_RADIAL_CELLS ** 2
VOXEL_QUERY_BLOCK = 1 << 22  # voxels per summed-area query block (16 MB of int32)


def revolution_joint(spec) -> int | None:
    """Index of the first revolute joint about the world z axis that covers a full turn,
    when every joint before it keeps the z axis in place (prismatic or revolute along z,
    origins on it); None when there is none."""
    chain = as_chain(spec)
    for i, j in enumerate(chain.joints):
        axis = np.asarray(j.axis, dtype=float)
        along_z = abs(abs(axis[2]) - 1.0) < 1e-12
        on_axis = abs(j.origin[0]) < 1e-12 and abs(j.origin[1]) < 1e-12
        if not (along_z and on_axis):
            return None
        if j.kind == "revolute" and j.upper - j.lower >= 2 * math.pi - 1e-9:
            return i
    return None


@dataclass
class RevolvedWorkspace:
    name: str
    joint: str  # the revolution joint
    cell_size_m: float
    samples: int
    volume_m3: float  # continuous, extrapolated to cell -> 0
    volume_uncertainty_m3: float
    volume_cells_m3: float  # cells of edge c counted whole (an upper estimate)
    volume_coarse_cells_m3: float  # the same at 2c
    convergence: list  # [(samples, volume_cells_m3)] after every doubling
    converged: bool
    tolerance: float
    bounds_fraction: float
    r_max_m: float
    z_range_m: tuple
    grid_r0: float = field(repr=False, default=0.0)
    grid_z0: float = field(repr=False, default=0.0)
    cells: np.ndarray = field(repr=False, default=None)  # (nr, nz) bool: C's occupancy

    @property
    def last_doubling_change(self) -> float:
        return doubling_change(self.convergence)

    def voxel_volume(self, voxel_size: float) -> float:
        """Volume (m^3) of the voxels of edge `voxel_size` (a grid with 0 on a boundary of
        every axis, like `voxels.VoxelGrid`) that the solid of revolution meets."""
        c = self.cell_size_m
        if not (math.isfinite(voxel_size) and voxel_size >= 2 * c):
            raise ValueError(f"voxel_size must be at least twice the cell size "
                             f"{2 * c:g} m (got {voxel_size!r})")
        nr, nz = self.cells.shape
        S = np.zeros((nr + 1, nz + 1), dtype=np.int32)
        S[1:, 1:] = self.cells.cumsum(0, dtype=np.int32).cumsum(1, dtype=np.int32)
        # one quadrant of the xy plane (the grid is symmetric about x = 0 and y = 0)
        k = int(math.ceil((self.r_max_m + c) / voxel_size))
        edges = np.arange(k + 1) * voxel_size
        x0, y0 = np.meshgrid(edges[:-1], edges[:-1], indexing="ij")
        r_lo = np.hypot(x0, y0).ravel()
        r_hi = np.hypot(x0 + voxel_size, y0 + voxel_size).ravel()
        a = np.clip(np.floor(r_lo / c).astype(np.int64), 0, nr)
        b = np.clip(np.ceil(r_hi / c).astype(np.int64), 0, nr)
        z_lo = math.floor((self.z_range_m[0] - c) / voxel_size)
        z_hi = math.ceil((self.z_range_m[1] + c) / voxel_size)
        zs = np.arange(z_lo, z_hi + 1) * voxel_size
        za = np.clip(np.floor((zs[:-1] - self.grid_z0) / c).astype(np.int64), 0, nz)
        zb = np.clip(np.ceil((zs[1:] - self.grid_z0) / c).astype(np.int64), 0, nz)
        occupied = 0
        step = max(1, VOXEL_QUERY_BLOCK // max(len(a), 1))  # z layers per block: memory flat
        for j in range(0, len(za), step):
            lo_z, hi_z = za[None, j:j + step], zb[None, j:j + step]
            count = (S[b[:, None], hi_z] - S[a[:, None], hi_z]
                     - S[b[:, None], lo_z] + S[a[:, None], lo_z])
            occupied += int(np.count_nonzero(count > 0))
        return float(4 * occupied * voxel_size ** 3)

    def to_json(self) -> dict:
        return {
            "model": self.name,
            "method": "solid of revolution about z: cross-section cells, Richardson to cell -> 0",
            "revolution_joint": self.joint,
            "volume_m3": self.volume_m3,
            "volume_uncertainty_m3": self.volume_uncertainty_m3,
            "cell_size_m": self.cell_size_m,
            "volume_cells_m3": self.volume_cells_m3,
            "volume_coarse_cells_m3": self.volume_coarse_cells_m3,
            "samples": self.samples,
            "bounds_fraction": self.bounds_fraction,
            "convergence": [{"samples": s, "volume_m3": v} for s, v in self.convergence],
            "converged": self.converged,
            "converged_criterion": f"last doubling of samples changed the cell volume by "
                                   f"< {self.tolerance:.2%}",
            "last_doubling_change": self.last_doubling_change,
            "r_max_m": self.r_max_m,
            "z_range_m": list(self.z_range_m),
        }


def _cell_volume(cells: np.ndarray, c: float) -> float:
    r = (np.arange(cells.shape[0]) + 0.5) * c
    return float(2 * math.pi * c * c * (cells.sum(axis=1) @ r))


def revolved_workspace(spec, cell_size: float = CELL_SIZE, tol: float = TOLERANCE,
                       max_samples: int = MAX_SAMPLES, seed: int = 0,
                       bounds_fraction: float = BOUNDS_FRACTION, free=None,
                       progress: bool = False) -> RevolvedWorkspace:
    """The tip set of `spec` as a solid of revolution (module doc); ValueError when the
    chain has no full-turn joint about z (`revolution_joint`)."""
    chain = as_chain(spec)
    i = revolution_joint(chain)
    if i is None:
        raise ValueError(f"{chain.name} has no full-turn revolute joint about the z axis: its "
                         f"workspace is not a solid of revolution (use reachable_workspace)")
    if not (math.isfinite(cell_size) and 1e-5 <= cell_size <= 0.05):
        raise ValueError(f"cell_size must be in [1e-5, 0.05] m (got {cell_size!r})")
    if isinstance(max_samples, bool) or not isinstance(max_samples, (int, np.integer)) \
            or not 10_000 <= max_samples <= 4_000_000_000:
        raise ValueError(f"max_samples must be an integer in [1e4, 4e9] (got {max_samples!r})")
    radius = reach_bound(chain) * 1.001
    nr = int(math.ceil(radius / cell_size)) + 2
    nz = 2 * nr
    if nr * nz > MAX_CELLS:
        raise ValueError(f"cell_size {cell_size:g} m gives {nr} x {nz} cells for a reach of "
                         f"{radius:.3f} m; use a cell_size >= {radius / MAX_RADIAL_CELLS:.2e} m")
    z0 = -nr * cell_size
    cells = np.zeros(nr * nz, dtype=bool)
    mask = np.ones(chain.num_dof, dtype=bool) if free is None else np.asarray(free, dtype=bool).copy()
    mask[i] = False  # the revolution joint stays at 0 (or its bound nearest 0)
    rng = np.random.default_rng(seed)
    from emrm_drake.runtime.simulation import Progress

    bar = Progress(max_samples, progress, f"cross-section {chain.name}", "samples")
    done, target, record = 0, min(START_SAMPLES, max_samples), []
    zmin, zmax, rmax = math.inf, -math.inf, 0.0
    inv = 1.0 / cell_size
    while True:
        m = min(CHUNK, target - done)
        qT = sample_with_bounds(chain, rng, m, mask, bounds_fraction)
        p = tip_positions_T(chain, qT).astype(float)
        r = np.hypot(p[0], p[1])
        rmax = max(rmax, float(r.max()))
        zmin, zmax = min(zmin, float(p[2].min())), max(zmax, float(p[2].max()))
        ir = np.clip((r * inv).astype(np.int64), 0, nr - 1)
        iz = np.clip(np.floor((p[2] - z0) * inv).astype(np.int64), 0, nz - 1)
        cells[ir * nz + iz] = True
        done += m
        bar.update(done)
        if done < target:
            continue
        record.append((done, _cell_volume(cells.reshape(nr, nz), cell_size)))
        if doubling_change(record) < tol or 2 * target > max_samples:  # nan: go on
            break
        target *= 2
    bar.close()
    grid = cells.reshape(nr, nz)
    v_fine = record[-1][1]
    v_coarse = _cell_volume(coarsen(grid), 2 * cell_size)
    volume = 2 * v_fine - v_coarse
    converged = bool(doubling_change(record) < tol)  # False for a single entry
    # A quarter of the first-order term Richardson removes (what a second-order rest can
    # be), plus the cells' growth still to come, twice (Richardson doubles the fine cells'
    # under-filling): the Aitken limit of the record, or, where the record supports none,
    # ten last doublings' worth.
    values = [v for _, v in record]
    limit = aitken_limit(values)
    last = abs(values[-1] - values[-2]) if len(values) >= 2 else values[-1]
    to_come = abs(limit - values[-1]) if math.isfinite(limit) else 10 * last
    uncertainty = 0.25 * abs(v_coarse - v_fine) + 2 * max(to_come, last if not converged else 0.0)
    return RevolvedWorkspace(chain.name, chain.joints[i].name, cell_size, done, volume,
                             uncertainty, v_fine, v_coarse, record, bool(converged), tol,
                             bounds_fraction, rmax, (zmin, zmax), 0.0, z0, grid)


def plot_cross_section(result: RevolvedWorkspace, title: str | None = None):
    """The cross-section C in (r, z), mm; the solid is C turned about the z axis."""
    from matplotlib.figure import Figure

    c = result.cell_size_m * 1e3
    nr, nz = result.cells.shape
    fig = Figure(figsize=(6, 5))
    ax = fig.subplots()
    ext = [0, nr * c, result.grid_z0 * 1e3, result.grid_z0 * 1e3 + nz * c]
    ax.imshow(np.ma.masked_equal(result.cells.T.astype(float), 0.0), origin="lower", extent=ext,
              cmap="viridis", vmin=0, vmax=1.5, interpolation="nearest")
    ax.set_xlim(0, result.r_max_m * 1e3 * 1.05 + 5)
    ax.set_ylim(result.z_range_m[0] * 1e3 - 10, result.z_range_m[1] * 1e3 + 10)
    ax.set_aspect("equal")
    ax.set_xlabel("distance from the z axis r (mm)")
    ax.set_ylabel("z (mm)")
    ax.set_title(title or f"{result.name}: cross-section of the solid of revolution\n"
                 f"V = {result.volume_m3 * 1e3:.3f} +- {result.volume_uncertainty_m3 * 1e3:.3f} L, "
                 f"{result.samples:,} samples, {c:g} mm cells", fontsize=10)
    fig.tight_layout()
    return fig


def cell_for(spec, voxel_size: float) -> float:
    """Cross-section cells a tenth of the voxel (at most CELL_SIZE), but no finer than the
    grid's bound for this arm's reach."""
    return max(min(CELL_SIZE, voxel_size / 10),
               reach_bound(spec) * 1.001 / (MAX_RADIAL_CELLS - 4))


def measure_workspace(spec, voxel_size: float = 0.005, samples: int = 16_000_000, seed: int = 0,
                      tol: float = 0.01, progress: bool = False) -> dict:
    """The workspace as the docs report it: the Monte-Carlo occupancy (its symmetry indices,
    and a lower bound of the voxel volume) with the stopping rule `tol` under the cap
    `samples`; and, when the arm is a solid of revolution, its continuous volume and exact
    voxel volumes at voxel_size and twice it. `volume` says which number stands for the arm
    and whether it is a lower bound."""
    from emrm_drake.analysis.voxels import samples_to_converge
    from emrm_drake.analysis.workspace import reachable_workspace

    mc = reachable_workspace(spec, samples, voxel_size, seed=seed, progress=progress, tol=tol)
    out = {"monte_carlo": mc, "revolved": None}
    if revolution_joint(spec) is not None:
        rev = revolved_workspace(spec, seed=seed, progress=progress,
                                 cell_size=cell_for(spec, voxel_size))
        exact = {h: rev.voxel_volume(h) for h in (voxel_size, 2 * voxel_size)}
        out["revolved"] = rev
        out["volume"] = {
            "method": "solid of revolution (exact voxel volumes from the cross-section)",
            "voxel_size_m": voxel_size, "voxel_volume_m3": exact[voxel_size],
            "coarse_voxel_volume_m3": exact[2 * voxel_size],
            "continuous_volume_m3": rev.volume_m3,
            "continuous_volume_uncertainty_m3": rev.volume_uncertainty_m3,
            # an unconverged cross-section misses cells: its voxel count is a lower bound
            "lower_bound": not rev.converged, "converged": rev.converged,
            "cross_section_last_doubling_change": rev.last_doubling_change,
            "monte_carlo_share_of_exact": mc.volume_m3 / exact[voxel_size]}
    else:
        out["volume"] = {
            "method": "Monte Carlo with bound-including sampling and a stopping rule",
            "voxel_size_m": voxel_size, "voxel_volume_m3": mc.volume_m3,
            "coarse_voxel_volume_m3": mc.volume_coarse_m3,
            "extrapolated_voxel_volume_m3": mc.volume_extrapolated_m3,
            "extrapolated_error_m3": mc.volume_extrapolated_error_m3,
            "samples_to_converge_estimate": samples_to_converge(mc.convergence, tol),
            "lower_bound": not mc.converged, "converged": mc.converged}
    return out


def comparison_verdicts(data: dict) -> dict:
    """The dissertation's three Fig. 19-20 claims, each 'holds', 'refuted' or 'not resolved',
    from `emrm workspace --compare`'s comparison.json (the EMRM first, then the JPL arms of
    the same link and the same maximum length)."""
    emrm, same_link, same_len = (data[k] for k in list(data)[:3])
    ev = emrm["volume"]
    # the EMRM's exact (or converged) volume against each JPL lower bound: a lower bound
    # above the exact value settles the ordering; an unconverged EMRM settles nothing
    smaller = "not resolved"
    if not ev["lower_bound"]:
        jv = [d["volume"]["voxel_volume_m3"] for d in (same_link, same_len)]
        smaller = "holds" if all(ev["voxel_volume_m3"] < v for v in jv) else (
            "refuted" if all(not d["volume"]["lower_bound"] for d in (same_link, same_len))
            else "not resolved")
    rot = {k: d["symmetry_verdicts"]["rotational"]["verdict"] for k, d in data.items()}
    emrm_sym = {"symmetric": "holds", "asymmetric": "refuted"}.get(rot[list(data)[0]],
                                                                   "not resolved")
    jpl_rot = [rot[k] for k in list(data)[1:3]]
    jpl_asym = ("holds" if all(r == "asymmetric" for r in jpl_rot) else
                "refuted" if all(r == "symmetric" for r in jpl_rot) else "not resolved")
    mirrors = [d["symmetry_verdicts"][k]["verdict"] for d in (same_link, same_len)
               for k in ("mirror_xz", "mirror_yz")]
    return {"emrm_smaller": smaller, "emrm_symmetric": emrm_sym, "jpl_asymmetric": jpl_asym,
            "jpl_mirror_symmetric": all(v == "symmetric" for v in mirrors)}
