"""The analysis subcommands: `emrm workspace`, `emrm manipulability`, `emrm singularities`
and `emrm design` (each writes JSON and PNGs into --out; see docs/analysis.md)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from emrm_drake.cli.args import (DeprecatedOption, UsageError, add_out_arg, add_seed_arg,
                                 float_in_range,
                                 int_in_range, writes_run_directory)
from emrm_drake.cli.arm import add_model_args, spec_from_args
from emrm_drake.analysis.manipulability import GOAL_POSITION, GOAL_RPY, DISSERTATION_CONDITION
from emrm_drake.arm.spec import ArmSpec, as_chain
from emrm_drake.runtime import files
from emrm_drake.runtime.simulation import terminal_progress



def _progress():
    return terminal_progress()


# --------------------------------------------------------------------------- workspace


def _convergence_figure(results, labels):
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6.4, 4.4))
    ax = fig.subplots()
    for r, label in zip(results, labels):
        s = [c[0] for c in r.convergence]
        v = np.array([c[1] for c in r.convergence]) * 1e3
        ax.plot(s, v, "o-", label=f"{label} ({r.voxel_size_m * 1e3:g} mm voxels)")
        ax.axhline(r.volume_coarse_m3 * 1e3, ls=":", color=ax.lines[-1].get_color(), lw=0.8)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("samples")
    ax.set_ylabel("occupied volume (litre = 1e-3 m^3)")
    ax.set_title("volume against sample count (dotted: at twice the voxel edge)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def _volume_line(name: str, v: dict) -> str:
    h = v["voxel_size_m"] * 1e3
    line = f"{name}: voxel volume {v['voxel_volume_m3'] * 1e3:.3f} L at {h:g} mm voxels "
    if "continuous_volume_m3" in v and v["lower_bound"]:
        return line + (f"(a lower bound: the cross-section has not converged, its last "
                       f"doubling added {v['cross_section_last_doubling_change']:.2%}); "
                       f"continuous {v['continuous_volume_m3'] * 1e3:.3f} +- "
                       f"{v['continuous_volume_uncertainty_m3'] * 1e3:.3f} L")
    if v["lower_bound"]:
        need = v.get("samples_to_converge_estimate")
        return line + ("(a lower bound, not converged; " + _extrapolation_text(v) + "; "
                       + (f"about {need:,} samples would converge)" if need else
                          "the record does not say how many samples would converge)"))
    if "continuous_volume_m3" in v:
        return line + (f"({v['coarse_voxel_volume_m3'] * 1e3:.3f} L at {2 * h:g} mm), continuous "
                       f"{v['continuous_volume_m3'] * 1e3:.3f} +- "
                       f"{v['continuous_volume_uncertainty_m3'] * 1e3:.3f} L")
    return line + f"({v['coarse_voxel_volume_m3'] * 1e3:.3f} L at {2 * h:g} mm), converged"


def _extrapolation_text(v: dict) -> str:
    x, e = v["extrapolated_voxel_volume_m3"], v["extrapolated_error_m3"]
    if x is None or not math.isfinite(x):
        return "no extrapolation: the record's changes do not shrink"
    return f"extrapolated {x * 1e3:.1f} +- {e * 1e3:.1f} L"


def _measure(spec, args) -> dict:
    from emrm_drake.analysis import solid_of_revolution as sr

    try:
        return sr.measure_workspace(spec, args.voxel * 1e-3, args.samples, seed=args.seed,
                                    tol=args.tol, progress=_progress())
    except ValueError as e:
        raise UsageError(str(e)) from None


def _workspace_json(m: dict) -> dict:
    data = m["monte_carlo"].to_json()
    data["volume"] = m["volume"]
    if m["revolved"] is not None:
        data["solid_of_revolution"] = m["revolved"].to_json()
    return data


@writes_run_directory
def _workspace(args) -> int:
    from emrm_drake.analysis import link_study as ls
    from emrm_drake.analysis import solid_of_revolution as sr
    from emrm_drake.analysis import workspace as ws

    out = args.work
    spec = spec_from_args(args.model, args.modules)
    if args.compare and not isinstance(spec, ArmSpec):
        raise UsageError("--compare compares an EMRM with the JPL arms: use --model emrm")
    m = _measure(spec, args)
    main = m["monte_carlo"]
    files.write_json(out / "workspace.json", _workspace_json(m))
    name = as_chain(spec).name
    files.save_figure(ws.plot_projections([main], [name], f"{name}: reachable workspace "
                                       f"({main.samples:,} samples)"), out / "workspace_projections.png")
    files.save_figure(_convergence_figure([main], [name]), out / "workspace_convergence.png")
    if m["revolved"] is not None:
        files.save_figure(sr.plot_cross_section(m["revolved"]), out / "workspace_cross_section.png")
    print(_volume_line(name, m["volume"]))
    rotational = ws.symmetry_verdict(main.symmetry_by_resolution, "rotational")["verdict"]
    print(f"{name}: symmetry at {main.symmetry_voxel_size_m * 1e3:g} mm: rotational "
          f"{main.rotational_symmetry:.3f} ({rotational}), mirror x-z "
          f"{main.mirror_symmetry_xz:.3f}, y-z {main.mirror_symmetry_yz:.3f}; halves agree "
          f"on {main.symmetry_noise_floor_iou:.1%} of their voxels")
    if main.convergence_note() and m["revolved"] is None:
        print(f"{name}: {main.convergence_note()}")
    elif m["revolved"] is not None and not m["revolved"].converged:
        print(f"{name}: NOT CONVERGED: the cross-section's last doubling of "
              f"{m['revolved'].samples:,} samples added {m['revolved'].last_doubling_change:.2%} "
              f"(criterion < {m['revolved'].tolerance:.1%}); its voxel volumes are lower bounds")
    if args.compare:
        _compare(spec, m, args, out)
    if args.link_study:
        h = args.voxel * 1e-3
        study = ls.link_study(samples=min(args.samples, 2_000_000), voxel_size=h, seed=args.seed)
        files.save_figure(ls.plot_link_study(study), out / "link_study.png")
        files.write_json(out / "link_study.json", {
            case: {"dimension": d["dimension"], "volume_m3": d["result"].volume_m3,
                   "voxel_size_m": d["result"].voxel_size_m, "samples": d["result"].samples,
                   "bbox_min_m": d["result"].bbox_min_m, "bbox_max_m": d["result"].bbox_max_m}
            for case, d in study.items()})
    print(f"wrote {args.out}")
    return 0


def _compare(spec, m, args, out):
    from emrm_drake.analysis import workspace as ws

    jpls = {"JPL, same link length": ws.jpl_same_link_length(),
            "JPL, same maximum length": ws.jpl_same_total_length(spec)}
    measured = {f"EMRM ({spec.modules} modules)": m}
    for label, jspec in jpls.items():
        measured[label] = _measure(jspec, args)
        print(_volume_line(label, measured[label]["volume"]))
    lengths = {f"EMRM ({spec.modules} modules)": (spec.nominal_length, spec.max_length)}
    lengths.update({k: (j.nominal_length, j.nominal_length) for k, j in jpls.items()})
    data = {label: dict(_workspace_json(r), nominal_length_m=lengths[label][0],
                        max_length_m=lengths[label][1],
                        link_length_m=getattr(jpls.get(label), "link_length", None))
            for label, r in measured.items()}
    files.write_json(out / "comparison.json", data)
    results = {k: r["monte_carlo"] for k, r in measured.items()}
    files.save_figure(ws.plot_projections(results.values(), list(results),
                                       "EMRM and JPL serpentine workspaces "
                                       "(the dissertation's Fig. 20)"),
                   out / "comparison_projections.png")
    files.save_figure(_convergence_figure(results.values(), list(results)),
                   out / "comparison_convergence.png")
    files.write_text(out / "comparison.md", comparison_markdown(data))


def _fmt_volume(v: dict) -> str:
    if v["lower_bound"]:
        return f">= {v['voxel_volume_m3'] * 1e3:.1f} (not converged)"
    return f"{v['voxel_volume_m3'] * 1e3:.2f}"


def resolution_text(d: dict, key: str) -> str:
    """A symmetry index at every voxel edge where it is resolved (`symmetry_verdict`)."""
    v = d["symmetry_verdicts"][key]
    rows = {s["voxel_size_m"]: s for s in d["symmetry_by_resolution"]}
    sizes = v["resolved_voxel_sizes_m"]
    if not sizes:
        return "not resolved at any voxel edge"
    return ", ".join(f"{rows[h][key]:.3f} at {h * 1e3:g} mm (halves agree on "
                     f"{rows[h]['noise_floor_iou']:.1%})" for h in sizes)


def comparison_markdown(data: dict) -> str:
    """The written verdict on the dissertation's Fig. 19-20 claims, from the measured numbers."""
    labels = list(data)
    emrm, same_link, same_len = (data[k] for k in labels)
    h = emrm["volume"]["voxel_size_m"] * 1e3
    lines = ["# EMRM against the JPL serpentine arm (the dissertation's Fig. 19-20)", "",
             f"Voxel {h:g} mm. Volumes: the EMRM's from its solid of revolution (exact at the "
             "voxel edge), the JPL arms' by Monte Carlo, a lower bound unless converged "
             "(the last doubling of the samples changed it by less than the stopping rule). "
             "Symmetry indices: 1 = invariant, at each voxel edge where two half-samplings "
             "agree on >= 98 % of their voxels (definitions in "
             "`emrm_drake/analysis/workspace.py`).", "",
             "| arm | straight / max length (mm) | samples | voxel volume (L) | at 2x voxel (L) | "
             "rotational | mirror x-z | mirror y-z |", "|---|---|---|---|---|---|---|---|"]
    for k, d in data.items():
        v = d["volume"]
        coarse = f"{v['coarse_voxel_volume_m3'] * 1e3:.2f}"
        lines.append(f"| {k} | {d['nominal_length_m'] * 1e3:.0f} / {d['max_length_m'] * 1e3:.0f} | "
                     f"{d['samples']:,} | {_fmt_volume(v)} | {coarse} | "
                     f"{d['rotational_symmetry']:.3f} | "
                     f"{d['mirror_symmetry_xz']:.3f} | {d['mirror_symmetry_yz']:.3f} |")
    ev = emrm["volume"]
    if "continuous_volume_m3" in ev:
        lines += ["", f"EMRM continuous volume {ev['continuous_volume_m3'] * 1e3:.3f} +- "
                  f"{ev['continuous_volume_uncertainty_m3'] * 1e3:.3f} L; its Monte-Carlo voxel "
                  f"count reaches {ev['monte_carlo_share_of_exact']:.1%} of the exact voxel "
                  "volume (the Monte-Carlo value is a lower bound of it)."]
    loose = [(k, d) for k, d in data.items() if d["volume"]["lower_bound"]]
    if loose:
        lines += ["", "**Lower bounds:** " + "; ".join(
            f"{k}: the last doubling added {d['last_doubling_change']:.1%}; "
            + _extrapolation_text(d["volume"])
            for k, d in loose) + "."]
    from emrm_drake.analysis.solid_of_revolution import comparison_verdicts

    v = comparison_verdicts(data)
    ratio1 = same_link["volume"]["voxel_volume_m3"] / ev["voxel_volume_m3"]
    ratio2 = same_len["volume"]["voxel_volume_m3"] / ev["voxel_volume_m3"]
    at_least = "at least " if loose else ""
    if loose:  # a lower bound is never rounded up
        ratio1, ratio2 = math.floor(ratio1), math.floor(ratio2)
    lines += ["", "## Verdict", "",
              f"- *EMRM smaller than JPL*: {v['emrm_smaller']}. The JPL arm's volume is "
              f"{at_least}{ratio1:.0f}x the EMRM's at the same link length (the "
              f"dissertation's setting) and {at_least}{ratio2:.0f}x at the same maximum length "
              "(a fair setting the dissertation does not show). The reason is the bending range, not the length: each EMRM "
              "module bends once (+-45 deg) and its first link cannot leave the z axis, so two "
              "modules turn the tip by at most 90 deg and the workspace is a thick cap; three "
              "JPL universal joints turn it by up to 135 deg about two axes each.",
              f"- *EMRM symmetric about z*: {v['emrm_symmetric']} (rotational index "
              f"{resolution_text(emrm, 'rotational')}): the axial joint of module 1 turns the "
              "whole arm about z through +-180 deg, so the set is exactly invariant.",
              f"- *JPL not symmetric*: {v['jpl_asymmetric']} for rotation about z (index "
              f"{resolution_text(same_link, 'rotational')} at the same link length; "
              f"{resolution_text(same_len, 'rotational')} at the same maximum length): its x-y "
              "projection is a rounded square, because pitch and yaw are each limited to "
              "+-45 deg, and its x-z and y-z projections differ (pitch comes before yaw); a "
              "turn by 180 deg maps it onto itself. It "
              + ("is mirror-symmetric across both the x-z and y-z planes (symmetric joint "
                 "ranges about y and x), so the dissertation's word 'asymmetric' is true only of "
                 "rotation about z." if v["jpl_mirror_symmetric"] else
                 "is not shown to be mirror-symmetric at these sample counts (its joint ranges "
                 "are symmetric about y and x), so the mirror symmetry is not resolved."), ""]
    return "\n".join(lines)


# --------------------------------------------------------------------------- manipulability


def _parse_q(spec, values):
    chain = as_chain(spec)
    if values is None:
        return None
    if len(values) != chain.num_dof:
        raise UsageError(f"--q must give {chain.num_dof} values for {chain.name} "
                         f"(got {len(values)})")
    q = np.asarray(values, dtype=float)
    for j, x in zip(chain.joints, q):
        if not (j.lower - 1e-12 <= x <= j.upper + 1e-12):
            unit = "m" if j.kind == "prismatic" else "rad"
            raise UsageError(f"--q: {j.name} must be in [{j.lower:g}, {j.upper:g}] {unit} (got {x:g})")
    return q


def _pose_report(spec, q) -> dict:
    from emrm_drake.analysis import manipulability as mn
    from emrm_drake.mechanics.kinematics import forward_kinematics

    m = mn.measures(spec, q)
    e = mn.velocity_ellipsoids(spec, q)
    return {
        "q": q.tolist(),
        "tip_position_m": forward_kinematics(spec, q)[:3, 3].tolist(),
        "singular_values": m["singular_values"].tolist(),
        "condition_number": float(m["condition_number"]),
        "inverse_condition_number": float(m["inverse_condition_number"]),
        "yoshikawa": float(m["yoshikawa"]),
        "translational": {"semi_axes_m_per_s": e["translational"]["semi_axes"].tolist(),
                          "axes_columns": e["translational"]["axes"].tolist(),
                          "eq28_form_diagonal_per_(mm/s)^2":
                              (e["translational"]["quadratic_form_diagonal"] * 1e-6).tolist()},
        "rotational": {"semi_axes_rad_per_s": e["rotational"]["semi_axes"].tolist(),
                       "axes_columns": e["rotational"]["axes"].tolist(),
                       "eq29_form_diagonal_per_(rad/s)^2":
                           e["rotational"]["quadratic_form_diagonal"].tolist()},
        "dissertation_eq30_candidates": mn.dissertation_eq30_candidates(spec, q),
    }


@writes_run_directory
def _manipulability(args) -> int:
    from emrm_drake.analysis import manipulability as mn

    out = args.work
    spec = spec_from_args(args.model, args.modules)
    chain = as_chain(spec)
    dissertation_arm = isinstance(spec, ArmSpec) and chain.num_dof == 7
    q = _parse_q(spec, args.q)
    data = {"model": chain.name, "jacobian": "tip point, rows [omega; v_tip], scaled by R = "
                                             "diag(max joint rates)",
            "max_joint_rates": chain.velocity_limits.tolist()}
    if q is not None:
        data["at_q"] = _pose_report(spec, q)
    if dissertation_arm:
        data["dissertation_condition"] = _pose_report(spec, np.array(DISSERTATION_CONDITION))
        data["dissertation_condition"]["reading"] = ("revolute values as printed; extensions 0 "
                                             "(pi/8 m is outside the 0..30 mm stroke)")
        full = np.array(DISSERTATION_CONDITION)
        full[[0, 3]] = chain.upper_limits[[0, 3]]
        data["dissertation_condition_full_extension"] = _pose_report(spec, full)
        data["dissertation_printed"] = {"eq28_diagonal_per_(mm/s)^2": [8.00e-5, 1.99e-5, 0.001],
                                "eq29_diagonal_per_(rad/s)^2": [1.0822, 0.5564, 0.6506],
                                "eq30": 1.5e-5,
                                "eq28_29_min_over_max_coefficient": 1.99e-5 / 1.0822}
        best, best_res = None, None
        rng = np.random.default_rng(args.seed)
        starts = [np.zeros(7)] + [rng.uniform(chain.lower_limits, chain.upper_limits)
                                  for _ in range(args.ik_starts - 1)]
        solutions = []
        for q0 in starts:
            qs, res = mn.solve_pose(spec, GOAL_POSITION, GOAL_RPY, q0)
            solutions.append((res, qs))
            if best is None or res < best_res:
                best, best_res = qs, res
        goal = _pose_report(spec, best)
        goal.update({"goal_position_m": list(GOAL_POSITION), "goal_rpy_rad": list(GOAL_RPY),
                     "position_error_m": best_res[0], "rotation_error_rad": best_res[1],
                     "ik_starts": len(starts)})
        inv = [float(mn.measures(spec, s)["inverse_condition_number"]) for r, s in solutions
               if abs(r[0] - best_res[0]) < 1e-4 and abs(r[1] - best_res[1]) < 1e-3]
        goal["inverse_condition_number_range_over_equivalent_solutions"] = [min(inv), max(inv)]
        data["goal_pose"] = goal
    wmap = mn.workspace_map(spec, args.samples, seed=args.seed)
    data["workspace_map"] = {"samples": wmap["samples"], "overall": wmap["overall"],
                             "statistic": "max over the configurations in each (r, z) bin"}
    goal_tip = np.array(data["goal_pose"]["tip_position_m"]) if dissertation_arm else None
    files.save_figure(mn.plot_workspace_map(wmap, goal_tip, f"{chain.name}: best manipulability "
                                         f"per (r, z), {wmap['samples']:,} configurations"),
                   out / "manipulability_map.png")
    files.write_json(out / "manipulability.json", data)
    if dissertation_arm:
        s = data["dissertation_condition"]
        print(f"the dissertation's condition: kappa {s['condition_number']:.2f}, 1/kappa "
              f"{s['inverse_condition_number']:.4f}, w {s['yoshikawa']:.3e}")
        g = data["goal_pose"]
        print(f"goal pose: residual {g['position_error_m'] * 1e3:.2f} mm / "
              f"{g['rotation_error_rad']:.2e} rad; 1/kappa {g['inverse_condition_number']:.4f}")
    print(f"wrote {args.out}")
    return 0


# --------------------------------------------------------------------------- singularities


@writes_run_directory
def _singularities(args) -> int:
    from emrm_drake.analysis import singularity as sg

    out = args.work
    spec = ArmSpec()
    rows = sg.check_table2(spec, args.samples, args.seed)
    found_in = sg.search(spec, args.starts, args.seed, limits=True, progress=_progress())
    found_out = sg.search(spec, args.starts, args.seed + 1, limits=False, progress=_progress())
    g_in, g_out = sg.summarize_search(found_in), sg.summarize_search(found_out)
    files.write_json(out / "singularities.json", {
        "tolerance": {"ratio": sg.SINGULAR_TOL, "definition": "sigma_6/sigma_1 of the tip "
                      "Jacobian with v rows / straight length"},
        "joint_order": list(sg.DISSERTATION_JOINT_ORDER), "table2": rows,
        "search_within_limits": {"groups": g_in, "minima": found_in},
        "search_full_turn": {"groups": g_out, "minima": found_out}})
    files.write_text(out / "table2.md", sg.table_markdown(rows, g_in, g_out))
    for r in rows:
        print(f"row {r['row']:2d}: {r['verdict']}")
    print(f"wrote {args.out}")
    return 0


# --------------------------------------------------------------------------- design


@writes_run_directory
def _design(args) -> int:
    from emrm_drake.analysis import design as ds

    out = args.work
    dissertation_forms = ds.dissertation_closed_forms()
    form_counts = list(dissertation_forms["W_m3"])
    Ws, Ts = list(dissertation_forms["W_m3"].values()), list(dissertation_forms["T_Nm"].values())
    rows = ds.model_objectives(range(1, args.max_modules + 1), args.samples, seed=args.seed,
                               progress=_progress())
    for r in rows:
        r["T_drake_Nm"] = ds.drake_joint3_torque(ArmSpec(modules=r["modules"]), r["T_argmax_q"])
    Wm, Tm = [r["W_m3"] for r in rows], [r["T_Nm"] for r in rows]
    n4 = min(4, len(rows))
    shapes = (0.0, 0.5, 1.0, 2.0, 4.0, 8.0, 16.0)
    data = {
        "dissertation_closed_forms": {
            "modules": form_counts, "W_m3": Ws, "T_Nm": Ts,
            "symbols": dissertation_forms["symbols"],
            "decision": ds.decide(Ws, Ts, form_counts, args.K1, args.shape),
            "argmax_vs_K1_by_shape": ds.argmax_map(Ws, Ts, form_counts, shapes)},
        "model": {"rows": rows,
                  "decision_1_to_4": ds.decide(Wm[:n4], Tm[:n4], range(1, n4 + 1), args.K1, args.shape),
                  f"decision_1_to_{len(rows)}": ds.decide(Wm, Tm, range(1, len(rows) + 1),
                                                          args.K1, args.shape),
                  "argmax_vs_K1_by_shape_1_to_4": ds.argmax_map(Wm[:n4], Tm[:n4], range(1, n4 + 1), shapes),
                  f"argmax_vs_K1_by_shape_1_to_{len(rows)}": ds.argmax_map(
                      Wm, Tm, range(1, len(rows) + 1), shapes)},
        "sweep_deg": list(ds.SWEEP_DEG), "K1": args.K1, "utility_shape_a": args.shape,
    }
    data["two_modules_if"] = {
        "dissertation_closed_forms": ds.conditions_for(Ws, Ts, form_counts, 2, args.K1, args.shape),
        "model_1_to_4": ds.conditions_for(Wm[:n4], Tm[:n4], range(1, n4 + 1), 2, args.K1,
                                          args.shape)}
    files.write_json(out / "design.json", data)
    dissertation_rows = {"modules": form_counts, "W_m3": Ws, "T_Nm": Ts,
                         "decision": data["dissertation_closed_forms"]["decision"]}
    model_rows = {"modules": list(range(1, n4 + 1)), "W_m3": Wm[:n4], "T_Nm": Tm[:n4],
                  "decision": data["model"]["decision_1_to_4"]}
    files.save_figure(ds.plot_design(dissertation_rows, model_rows,
                                     "Module-count design (the dissertation's Fig. 6-8)"),
                   out / "design.png")
    print(f"argmax (K1 = {args.K1:g}, a = {args.shape:g}): the dissertation's forms "
          f"{data['dissertation_closed_forms']['decision']['argmax_modules']}, model 1..4 "
          f"{data['model']['decision_1_to_4']['argmax_modules']}, model 1..{len(rows)} "
          f"{data['model'][f'decision_1_to_{len(rows)}']['argmax_modules']}")
    for key, c in data["two_modules_if"].items():
        label = {"dissertation_closed_forms": "the dissertation's forms",
                 "model_1_to_4": "model 1..4"}[key]
        print(f"two modules win ({label}) only if {ds.conditions_text(c)}")
    for r in rows:
        change = r["W_last_doubling_change"]
        print(f"{r['modules']} module(s): W = {r['W_m3'] * 1e3:.4g} +- "
              f"{r['W_uncertainty_m3'] * 1e3:.2g} L"
              + ("" if r["W_converged"] else
                 " (not converged: " + (f"the last doubling changed it by {change:.2%}"
                                        if math.isfinite(change) else "one sample count only")
                 + f", criterion < {r['W_criterion']:.1%})")
              + f", T = {r['T_Nm']:.3g} N m")
    print(f"wrote {args.out}")
    return 0


# --------------------------------------------------------------------------- register


def register(sub) -> None:
    p = sub.add_parser("workspace", help="reachable workspace: volume (exact from the "
                                         "cross-section when the arm spins about z, else Monte "
                                         "Carlo with a stopping rule), symmetry, projections "
                                         "(the dissertation's Fig. 18-20)")
    add_model_args(p)
    p.add_argument("--samples", type=int_in_range(10_000, 2_000_000_000), default=16_000_000,
                   metavar="N", help="the Monte-Carlo cap: joint samples at most (default 16e6)")
    p.add_argument("--tol", type=float_in_range(1e-4, 0.5), default=0.01, metavar="F",
                   help="stopping rule: stop at the first doubling of the samples that changes "
                        "the volume by less (default 0.01)")
    p.add_argument("--voxel", type=float_in_range(0.5, 100.0, "mm"), default=5.0, metavar="MM",
                   help="voxel edge in mm (default 5)")
    add_seed_arg(p)
    p.add_argument("--compare", action="store_true",
                   help="also the JPL serpentine arms of the same link and maximum length")
    p.add_argument("--link-study", action="store_true",
                   help="also the single link's Fig. 18 study (bend / + rotation / all three)")
    add_out_arg(p, "runs/workspace")
    p.set_defaults(run=_workspace)

    p = sub.add_parser("manipulability", help="scaled-Jacobian ellipsoids, condition number, "
                                              "Yoshikawa measure and their workspace maps")
    add_model_args(p)
    p.add_argument("--q", type=float, nargs="+", default=None, metavar="Q",
                   help="a configuration to report (SI: m for extensions, rad otherwise; "
                        "default: the dissertation's condition of eq. 28-30)")
    p.add_argument("--samples", type=int_in_range(1_000, 10_000_000), default=200_000, metavar="N",
                   help="joint samples of the workspace maps")
    p.add_argument("--ik-starts", type=int_in_range(1, 1000), default=12,
                   help="random starts of the goal-pose inverse kinematics")
    add_seed_arg(p)
    add_out_arg(p, "runs/manipulability")
    p.set_defaults(run=_manipulability)

    p = sub.add_parser("singularities", help="check the dissertation's Table 2 and search for "
                                             "singular configurations")
    p.add_argument("--samples", type=int_in_range(1, 100_000), default=200, metavar="N",
                   help="configurations per Table 2 row (default 200)")
    p.add_argument("--starts", type=int_in_range(1, 10_000), default=40,
                   help="random starts of the sigma_min search, per search (default 40)")
    add_seed_arg(p)
    add_out_arg(p, "runs/singularities")
    p.set_defaults(run=_singularities)

    p = sub.add_parser("design", help="module-count design optimisation (the "
                                      "dissertation's eq. 2-5, Fig. 6-8)")
    p.add_argument("--samples", type=int_in_range(10_000, 1_000_000_000), default=64_000_000, metavar="N",
                   help="the cap of each candidate's workspace samples (default 64e6)")
    p.add_argument("--max-modules", type=int_in_range(1, 10), default=6,
                   help="the largest module count of the model's candidates")
    p.add_argument("--k1", type=float_in_range(0.0, 1.0), default=0.65, dest="K1",
                   metavar="K1", help="weight of the workspace utility (K2 = 1 - K1; "
                                      "default 0.65, the dissertation's)")
    p.add_argument("--K1", type=float_in_range(0.0, 1.0), dest="K1", action=DeprecatedOption,
                   new="--k1")
    p.add_argument("--shape", type=float_in_range(0.0, 50.0), default=1.0,
                   help="utility concavity a (0 = linear; default 1)")
    add_seed_arg(p)
    add_out_arg(p, "runs/design")
    p.set_defaults(run=_design)
