"""`emrm report`: every experiment behind a verdict on the dissertation, rerun, and one HTML
page of them.

Each experiment is one of the other commands, run in-process into DIR/<key> at the sizes
below (`--quick`: a smoke run in about a minute, whose verdicts may read "not resolved"),
then its JSON is read back for the verdicts: DIR/report.html and DIR/findings.json. The page
says on its first screen what it is and where each verdict's evidence is (its contents),
then gives the verdict table, per experiment the dissertation's statement, our figure or
table beside it, the verdict and the command that regenerates it (run as printed from
the repository's root), and the abbreviations it uses; figures are embedded so the page
stands alone, and every path it names is a final one, never the report's temporary. The
README's findings table is `findings_table` of the committed docs/findings.json, the
findings of a full run (a test keeps the two equal).
"""

from __future__ import annotations

import base64
import csv
import html
import json
import re
import shlex
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from emrm_drake.cli.args import UsageError, add_out_arg, check_out_file, writes_run_directory
from emrm_drake.runtime import files
from emrm_drake.systems.controllers import (BOUNDARY_LAYER, CONVENTIONAL, DISSERTATION,
                                            label)

VERDICTS = ("holds", "refuted", "does not follow from what is printed",
            "holds within these conditions", "not resolved")


@dataclass(frozen=True)
class Finding:
    key: str
    claim: str  # what the dissertation says, in a line
    verdict: str  # one of VERDICTS
    evidence: str  # the numbers behind the verdict

    def __post_init__(self):
        if self.verdict not in VERDICTS:
            raise ValueError(f"verdict {self.verdict!r} is not one of {VERDICTS}")


@dataclass(frozen=True)
class Experiment:
    key: str
    title: str  # the dissertation's figure or table
    dissertation_says: str
    full: tuple[str, ...]  # the command's arguments, without --out
    quick: tuple[str, ...]
    figures: tuple[str, ...]  # files of its out dir, embedded when present
    table: str | None  # a markdown file of its out dir, embedded
    findings: Callable[[Path], list[Finding]]
    # paths (from the working directory) the experiment reads: without them (an installed
    # wheel, outside a clone) it is left out, and the page says so
    needs: tuple[str, ...] = ()
    # commands run after it on its folder ("{out}" in an argument stands for it): a
    # figure that another command draws from the experiment's output
    then: tuple[tuple[str, ...], ...] = ()


def _json(path: Path) -> dict:
    return json.loads(path.read_text())


# --------------------------------------------------------------------------- verdicts


def _workspace_findings(d: Path) -> list[Finding]:
    from emrm_drake.analysis.solid_of_revolution import comparison_verdicts
    from emrm_drake.cli.analysis import resolution_text

    data = _json(d / "comparison.json")
    v = comparison_verdicts(data)
    emrm, link, same = (data[k] for k in list(data)[:3])
    ev = emrm["volume"]
    bound = lambda x: (">= " if x["volume"]["lower_bound"] else "") + \
        f"{x['volume']['voxel_volume_m3'] * 1e3:.1f} L"
    h = ev["voxel_size_m"] * 1e3
    how = ("exact" if "continuous_volume_m3" in ev and not ev["lower_bound"] else
           "a lower bound" if ev["lower_bound"] else "converged")
    size = (f"EMRM {ev['voxel_volume_m3'] * 1e3:.2f} L at {h:g} mm voxels, {how}"
            + (f" (continuous {ev['continuous_volume_m3'] * 1e3:.2f} L)"
               if "continuous_volume_m3" in ev else "")
            + f"; JPL {bound(link)} at the same link length, {bound(same)} at the same maximum "
              f"length" + (" (Monte-Carlo lower bounds)" if link["volume"]["lower_bound"] else ""))
    mirror = "yes" if v["jpl_mirror_symmetric"] else "not resolved"
    return [Finding("workspace_smaller", "the EMRM's workspace is smaller than the JPL "
                    "serpentine arm's (Fig. 19-20)", v["emrm_smaller"], size),
            Finding("emrm_symmetric", "the EMRM's workspace is symmetric about z (Fig. 20)",
                    v["emrm_symmetric"],
                    f"rotational index {resolution_text(emrm, 'rotational')}"),
            Finding("jpl_asymmetric", "the JPL arm's workspace is not (Fig. 20)",
                    v["jpl_asymmetric"],
                    f"rotational index {resolution_text(link, 'rotational')} (same link "
                    f"length); mirror-symmetric across both vertical planes: {mirror}")]


def _table2_findings(d: Path) -> list[Finding]:
    rows = _json(d / "singularities.json")["table2"]
    singular = [r for r in rows if r["verdict"] == "singular"]
    through_zero = [r["row"] for r in singular if "t3=2n pi" in r["condition"]]
    through_pi = [r["row"] for r in singular if "t3=(2n-1)pi" in r["condition"]
                  or "t3=(2n+1)pi," in r["condition"]]
    other = [r["row"] for r in singular if r["row"] not in through_zero + through_pi]
    none_real = [r["row"] for r in rows if r["verdict"] == "no real configuration"]
    not_singular = [r["row"] for r in rows if r["verdict"] == "not singular"]
    verdict = "holds within these conditions" if singular else "refuted"
    text = (f"rows {_list(through_zero)} singular through bend 1 = 0 (the only singular set "
            f"inside the joint limits); rows {_list(through_pi)} through theta_3 = +-pi "
            f"(module 2 folded back, outside the limits)"
            + (f"; rows {_list(other)} otherwise" if other else "")
            + (f"; row {_list(none_real)} has no real configuration" if none_real else "")
            + (f"; rows {_list(not_singular)} are not singular" if not_singular else ""))
    return [Finding("table2", "Table 2 lists the arm's singular configurations", verdict, text)]


def _list(xs) -> str:
    xs = list(xs)
    return ", ".join(map(str, xs)) if xs else "none"


def _manipulability_findings(d: Path) -> list[Finding]:
    data = _json(d / "manipulability.json")
    s = data["dissertation_condition"]
    kappa = s["condition_number"]
    printed = data["dissertation_printed"]["eq30"]
    return [Finding("eq30", f"eq. 30: the condition number at the dissertation's configuration is "
                    f"{printed:g}", "refuted" if printed < 1 <= kappa else "not resolved",
                    f"a condition number is >= 1; ours is {kappa:.1f} (1/kappa = "
                    f"{1 / kappa:.3g}); the dissertation's ratio of its eq. 28-29 coefficients is "
                    f"{data['dissertation_printed']['eq28_29_min_over_max_coefficient']:.3g}, "
                    "so 1.5e-5 reads as 1/kappa^2 at a slower extension rate than printed")]


def _design_findings(d: Path) -> list[Finding]:
    from emrm_drake.analysis.design import conditions_text

    data = _json(d / "design.json")
    forms = data["dissertation_closed_forms"]
    picks = lambda m: sorted({_argmax_at(p, data["K1"]) for p in m.values()})
    dissertation_picks = picks(forms["argmax_vs_K1_by_shape"])
    model_picks = picks(data["model"]["argmax_vs_K1_by_shape_1_to_4"])
    shapes = ", ".join(f"{float(a):g}" for a in forms["argmax_vs_K1_by_shape"])
    wins = forms["decision"]["argmax_modules"]
    verdict = "holds" if wins == 2 else "does not follow from what is printed"
    c = data["two_modules_if"]
    return [Finding("two_modules", "two modules are the best module count (eq. 2-5, Fig. 8)",
                    verdict,
                    f"the dissertation prints no U1, U2 and no constraint of eq. 3; at K1 = "
                    f"{data['K1']:g} and utility shapes a = {shapes} without a threshold its "
                    f"closed forms pick {_list(dissertation_picks)} modules and the model "
                    f"{_list(model_picks)} (of 1-4); two modules win if "
                    f"{conditions_text(c['dissertation_closed_forms'])} (closed forms, a = "
                    f"{c['dissertation_closed_forms']['utility_shape_a']:g}), if "
                    f"{conditions_text(c['model_1_to_4'])} (model)")]


def _design_study_findings(d: Path) -> list[Finding]:
    """The module count the closed loop needs for tasks of the dissertation's kind: holds
    where two modules is the fewest whose interval overlaps the best design's."""
    study = _json(d / "design_study.json")
    v = study["verdict"]
    cells = "; ".join(f"{r['modules']}: {r['successes']}/{r['runs']}" for r in study["results"])
    if v["smallest_modules"] is None or not v.get("resolved", True):
        verdict = "not resolved"
    elif v["smallest_modules"] == 2:
        verdict = "holds within these conditions"
    else:
        verdict = "refuted"
    return [Finding("two_modules_simulated", "two modules are the module count its tasks need "
                    "(ch. II), judged by closed-loop simulation of its setting", verdict,
                    f"{study['family']}, {study['count']} tasks per module count, reach and "
                    f"hold (modules: held/runs) {cells}; {v['text']} (docs/design.md)")]


def _argmax_at(points: list[dict], K1: float) -> int:
    """The module count a switch-point list gives at K1."""
    chosen = points[0]["modules"]
    for p in points:
        if p["from_K1"] <= K1 + 1e-9:
            chosen = p["modules"]
    return chosen


def _link_findings(d: Path) -> list[Finding]:
    v = _json(d / "metrics.json")["verdict"]
    conv = v["convergence"]
    joints = len(conv[DISSERTATION]["converges_per_joint"])
    b = sum(conv[DISSERTATION]["converges_per_joint"])
    s = sum(conv[CONVENTIONAL]["converges_per_joint"])
    return [Finding("belbic_converges", "BELBIC-SMC's errors converge while SMC's do not "
                    "(Fig. 22-24; our corrected reading)", "holds" if v["belbic_converges_and_smc_does_not"] else "refuted",
                    f"corrected BELBIC-SMC converges on {b} of {joints} joints, sign SMC on "
                    f"{s}; steady-error ranking "
                    + "; ".join(f"{kind}: {', '.join(v[f'ranking_by_steady_rms_{kind}'])}"
                                for kind in ("extensions", "revolutes")
                                if f"ranking_by_steady_rms_{kind}" in v)),
            Finding("belbic_chatters_less", "BELBIC-SMC chatters less than SMC (Fig. 22-24; "
                    "our corrected reading)",
                    "holds" if v["belbic_chatters_less_than_smc"] else "refuted",
                    f"control total variation ranking {', '.join(v['ranking_by_chattering_tv'])}"
                    " (the boundary layer chatters as little)")]


def _printed_findings(d: Path) -> list[Finding]:
    m = _json(d / "metrics.json")
    c = m["controllers"][DISSERTATION]
    conv = m["verdict"]["convergence"][DISSERTATION]["converges_per_joint"]
    rms = c["steady_rms_joint_error_per_joint"]
    return [Finding("belbic_as_printed", "BELBIC-SMC as printed (eq. 66-69) tracks the "
                    "reference", "holds" if all(conv) else "refuted",
                    f"steady RMS error {rms[0] * 1e3:.1f} mm (extension), "
                    f"{np.degrees(rms[1]):.0f} and {np.degrees(rms[2]):.0f} deg (rotation, "
                    f"bend); converges on {sum(conv)} of {len(conv)} joints: eq. 68's "
                    "integrand never carries the sign of s")]


def _case_findings(d: Path) -> list[Finding]:
    m = _json(d / DISSERTATION / "metrics.json")
    verdict = ("holds" if m["outcome"] == "reach-and-hold" else
               "not resolved" if m["outcome"] == "timeout" else "refuted")
    return [Finding("case_study", "with BELBIC-SMC the arm reaches the goal past the obstacle "
                    "without collision (ch. V, VII)", verdict,
                    f"outcome {m['outcome']}; final error {m['final_position_error_m'] * 1e3:.1f} mm"
                    + (f", entered the 4 mm surface at {m['time_to_goal_s']:.1f} s"
                       if m.get("time_to_goal_s") is not None else "")
                    + f"; {m.get('touch_steps', 0)} touch and {m['collision_steps']} "
                    "collision steps")]


def _robustness_findings(d: Path) -> list[Finding]:
    with open(d / "results.csv", newline="") as f:
        rows = [r for r in csv.DictReader(f) if r["status"] == "ok"]
    by = {}
    for r in rows:
        by.setdefault(r["controller"], []).append(r)
    med = lambda c, k: float(np.median([float(r[k]) for r in by[c]]))
    held = lambda c: sum(r["reach_and_hold"] == "true" for r in by[c])
    ext = med(DISSERTATION, "rms_error_extensions_m") / med(CONVENTIONAL, "rms_error_extensions_m")
    rev = med(DISSERTATION, "rms_error_revolutes_rad") / med(CONVENTIONAL, "rms_error_revolutes_rad")
    n = len(by[DISSERTATION])
    better = [ext < 1, rev < 1, held(DISSERTATION) >= held(CONVENTIONAL)]
    verdict = ("holds" if all(better) else "refuted" if not any(better[:2])
               else "holds within these conditions")
    return [Finding("robustness", "BELBIC-SMC tracks better than SMC under model uncertainty "
                    "(ch. VII)", verdict,
                    f"over {n} seeds at 5 % uncertainty (our corrected reading): reach and hold "
                    f"{held(DISSERTATION)} ({label(DISSERTATION)}) vs {held(CONVENTIONAL)} "
                    f"({label(CONVENTIONAL)}); median RMS "
                    f"error {ext:.2f}x sign SMC's on the extensions ({'better' if ext < 1 else 'worse'}), "
                    f"{rev:.2f}x on the revolutes ({'better' if rev < 1 else 'worse'})")]


# the held-out suite's sweeps, committed (docs/planning.md, "Measured fairly"): an hour of
# runs, so the report rereads them instead of rerunning them
PLANNING_RESULTS = ("docs/planning_results/field", "docs/planning_results/drake",
                    "docs/planning_results/ompl")
FIELD = "potential-field + OCA-IK (goal-aware)"
BASELINES = ("drake-diffik", "drake-trajopt", "ompl-guided OCA-IK")
GUIDED = "trajopt-guided OCA-IK"


def _planning_findings(d: Path) -> list[Finding]:
    """The field against Drake's and OMPL's planners on the held-out suite, per
    information mode and module count: refuted where a baseline's 95 % Wilson interval lies
    wholly above the field's, holds where the field's share is at least every baseline's,
    within these conditions otherwise (the intervals overlap)."""
    table = _json(d / "rates.json")["rates"]
    worse, lower, parts = [], [], []
    for mode in ("sensed", "nominal"):
        cell = lambda name: table.get(f"{name}, information={mode}", {})
        field = cell(FIELD)
        share = lambda c: f"{100 * c['held'] / c['runs']:.0f}" if c else "-"
        modules = sorted(field, key=int)
        for m in modules:
            f = field[m]
            for name in BASELINES:
                b = cell(name).get(m)
                if b is None:
                    continue
                if b["interval"][0] > f["interval"][1]:
                    worse.append(f"{name} at {m} modules ({mode})")
                elif b["held"] / b["runs"] > f["held"] / f["runs"]:
                    lower.append(f"{name} at {m} modules ({mode})")
        rows = [(FIELD.split(" (")[0], field)] + [(n, cell(n)) for n in BASELINES + (GUIDED,)]
        parts.append(f"{mode}: " + "; ".join(
            f"{n} {'/'.join(share(c.get(m)) for m in modules)} %" for n, c in rows))
        counts = sorted({field[m]["runs"] for m in modules})
    verdict = ("refuted" if worse else "holds within these conditions" if lower else "holds")
    note = (f"; a baseline's interval above the field's: {', '.join(worse)}" if worse else
            f"; a baseline higher, intervals overlapping: {', '.join(lower)}" if lower else "")
    return [Finding("planning_suite", "beyond the dissertation: with the same information the "
                    "planner + OCA-IK reaches and holds at least as often as Drake's and "
                    "OMPL's planners (docs/planning.md)", verdict,
                    f"held-out suite, {'/'.join(map(str, counts))} runs per module count "
                    f"(2/3/4/6 modules), pose reach and hold: " + ". ".join(parts) + note)]


EXPERIMENTS = (
    Experiment("workspace", "Fig. 18-20: reachable workspace, EMRM against the JPL arm",
               "the EMRM's workspace is smaller than the JPL serpentine arm's and symmetric "
               "about z, the JPL arm's is not",
               ("workspace", "--compare", "--link-study", "--samples", "256000000"),
               ("workspace", "--compare", "--samples", "200000", "--voxel", "10"),
               ("comparison_projections.png", "workspace_cross_section.png",
                "comparison_convergence.png", "link_study.png"), "comparison.md",
               _workspace_findings),
    Experiment("singularities", "Table 2: singular configurations",
               "the twelve rows of Table 2 are singular configurations of the arm",
               ("singularities",), ("singularities", "--samples", "10", "--starts", "3"),
               (), "table2.md", _table2_findings),
    Experiment("manipulability", "Eq. 28-30: manipulability at the dissertation's configuration",
               "velocity ellipsoids of eq. 28-29 and a condition number of 1.5e-5 (eq. 30)",
               ("manipulability",), ("manipulability", "--samples", "2000", "--ik-starts", "2"),
               ("manipulability_map.png",), None, _manipulability_findings),
    Experiment("design", "Eq. 2-5, Fig. 6-8: module-count design",
               "two modules maximise the aggregate utility AU = K1 U1 + K2 U2 at K1 = 0.65",
               ("design",), ("design", "--samples", "20000", "--max-modules", "3"),
               ("design.png",), None, _design_findings),
    Experiment("design_study", "Ch. II's design question, by simulation",
               "two modules suit the arm's tasks (chosen from the utility of eq. 2-5)",
               ("design-study", "open_reach", "--modules", "1-3", "--count", "30",
                "--workers", "2"),
               ("design-study", "open_reach", "--modules", "1-2", "--count", "2",
                "--workers", "1"),
               ("design_study.png",), "design_study.md", _design_study_findings,
               then=(("design-study-report", "{out}", "--md", "{out}/design_study.md",
                      "--plot", "{out}/design_study.png"),)),
    Experiment("link_example", "Fig. 15-17, 22-24: the single-link benchmark",
               "BELBIC-SMC's errors converge while SMC's do not, and it chatters less",
               ("link-example",), ("link-example", "--duration", "1"),
               ("fig16_tracking_errors.png", "fig17_control_inputs.png"), "summary.md",
               _link_findings),
    Experiment("link_example_printed", "Eq. 66-69 as printed, on the single link",
               "BELBIC-SMC as printed tracks the reference",
               ("link-example", "--include", "belbic_as_printed", "--controllers", DISSERTATION),
               ("link-example", "--include", "belbic_as_printed", "--controllers", DISSERTATION,
                "--duration", "1"),
               ("fig16_tracking_errors.png",), None, _printed_findings),
    Experiment("case_study", "Ch. V, VII: the case study",
               "the planner, the OCA-IK and BELBIC-SMC bring the tool to the goal past the "
               "obstacle", ("compare", "case_study", "--no-replay"),
               ("compare", "case_study", "--no-replay", "--duration", "3"),
               (f"{DISSERTATION}/path.png", f"{DISSERTATION}/errors.png"), "summary.md", _case_findings),
    Experiment("robustness", "Ch. VII: robustness under model uncertainty",
               "BELBIC-SMC outperforms SMC on the uncertain arm",
               ("sweep", "case_study", "--vary", f"controller={DISSERTATION},{CONVENTIONAL},{BOUNDARY_LAYER}",
                "--seeds", "1-10", "--workers", "2"),
               ("sweep", "case_study", "--vary", f"controller={DISSERTATION},{CONVENTIONAL}", "--seeds", "1-2",
                "--duration", "1", "--workers", "1"),
               ("box_plots.png",), "summary.md", _robustness_findings,
               then=(("sweep-plot", "{out}", "--x", "controller"),)),
    Experiment("planning_suite", "Beyond the dissertation: planning on a held-out suite",
               "the planner + OCA-IK brings the tool to the goal past obstacles (ch. IV-V; "
               "the dissertation compares it with no other planner)",
               ("suite-report", *PLANNING_RESULTS, "--suite", "runs/test_suite"),
               ("suite-report", *PLANNING_RESULTS, "--suite", "runs/test_suite"),
               ("planning_suite.png",), "suite_report.md", _planning_findings,
               needs=PLANNING_RESULTS),
)


# --------------------------------------------------------------------------- page

# The abbreviations and symbols the page prints, what each means (from the code that
# computes it: experiments/metrics.py, docs/controllers.md, docs/analysis.md,
# docs/planning.md), and a pattern that finds it in the page's text: the glossary lists
# those the page uses.
GLOSSARY = (
    ("EMRM", r"\bEMRM\b", "the modular extendable redundant manipulator, the dissertation's "
     "arm: N modules of three joints each (extension, axial rotation, bend) and an "
     "end-effector"),
    ("JPL arm", r"\bJPL\b", "the JPL (Jet Propulsion Laboratory) serpentine arm, the "
     "dissertation's comparator in ch. VII: three fixed links on universal joints"),
    ("DOF", r"\bDOF\b", "degrees of freedom"),
    ("OCA-IK", r"\bOCA-IK\b", "obstacle-collision-avoidance inverse kinematics (ch. III, eq. "
     "17-22): joint rates that track the planned tool path and keep the arm off the obstacles"),
    ("SMC, sign SMC", r"\bSMC\b", "sliding-mode control: the nominal model's force plus "
     "K_r sign(s) (eq. 59); smc-boundary replaces sign(s) by sat(s / phi), a boundary layer"),
    ("BELBIC-SMC", r"\bBELBIC", "SMC whose robust term u_p comes from a brain emotional "
     "learning based intelligent controller (eq. 60-69); 'corrected' is our reading of it "
     "that tracks, 'as printed' the equations as the dissertation prints them"),
    ("PD", r"\bPD\b", "proportional-derivative control plus gravity compensation, the "
     "industrial baseline"),
    ("RMS", r"\bRMS\b", "root mean square of the joint error q_d - q over the run; steady RMS: "
     "over its last third"),
    ("IAE", r"\bIAE\b", "integral of the absolute joint error over the run"),
    ("TV", r"\bTV\b", "total variation of the control u per second, sum |u_k+1 - u_k| / "
     "duration: how much it chatters"),
    ("HF", r"\bHF\b", "high-frequency power fraction of the control u: the share of its power "
     "spectrum (Welch, mean removed) above 10 x the reference frequency (the joint sine's; "
     "1 / duration in the case study), at most Nyquist / 5; shown as a percentage"),
    ("du sign changes", r"\bdu sign changes", "how often per second the control's increment "
     "changes sign (u reverses direction)"),
    ("effort", r"\beffort\b", "the integral of u^2 over the run"),
    ("q, q_d, e, u", r"\bq_d\b|\bu\^2|\bof u\b", "joint positions, their reference, the error "
     "e = q_d - q, and the generalized force (control) u"),
    ("s, alpha", r"\bsign\(s\)|\bsign of s\b", "the sliding variable s = edot + alpha e, "
     "alpha the sliding slope"),
    ("K_r, K_m, K", r"\bK_r\b|\bK_m\b", "the switching gain (K_r for SMC, K_m for BELBIC-SMC's "
     "robust term, equal by design), above the disturbance and model error it must dominate"),
    ("phi", r"\bphi\b", "the boundary layer's width in units of s (m/s or rad/s)"),
    ("h", r"\bK h\b", "the control period (1 ms)"),
    ("M0_jj", r"\bM0_jj\b", "joint j's entry of the nominal mass matrix's diagonal, at the "
     "start"),
    ("u_p", r"\bu_p\b", "BELBIC-SMC's robust term, in [-K_m, K_m]"),
    ("SI, MO", r"\bSI\b|\bMO\b", "BELBIC's sensory input (corrected: SI = mu s / phi) and model "
     "output MO = (G_A - G_OC) SI"),
    ("G_A, G_OC, G", r"\bG_A\b|\bG_OC\b", "BELBIC's learned amygdala and orbitofrontal weights "
     "per joint; G = G_A - G_OC"),
    ("mu, gamma, delta, rates", r"\bmu\b", "BELBIC-SMC's gains: mu scales the sensory "
     "input; gamma and delta weigh SI and u_p in the emotional cue EC = gamma SI + delta u_p; "
     "the rates are G_A's and G_OC's learning rates"),
    ("U1, U2, a", r"\bU1\b|\bU2\b", "the utilities of the workspace W (U1) and of the "
     "torque T saved (U2), u_a(x) = (1 - e^-ax) / (1 - e^-a) of the normalised objective, "
     "a the utility's shape (a = 0: linear; eq. 2-5)"),
    ("K1, K2, AU", r"\bK1\b|\bAU\b", "the weights of U1 and U2 (the dissertation's K1 = 0.65, "
     "K2 = 0.35) and the aggregate utility AU = K1 U1 + K2 U2 (eq. 5)"),
    ("kappa", r"\bkappa\b", "the condition number of the tip Jacobian, sigma_max / sigma_min "
     ">= 1 (eq. 30)"),
    ("sigma_6/sigma_1", r"\bsigma_6/sigma_1\b", "the smallest over the largest singular value "
     "of the length-normalised tip Jacobian: 0 at a singular configuration"),
    ("t2..t7, theta_i", r"\bt2=|\btheta_", "joint angles as Table 2 numbers them (theta_1 "
     "module 1's extension ... theta_7 the end-effector's rotation); n any integer"),
    ("A, B, L6", r"\bL6\b", "Table 2's lengths: A module 1's length plus its extension, B "
     "module 2's, L6 its second knuckle, read as the end-effector's length (AB = A B)"),
    ("OMPL", r"\bOMPL\b|\bompl-", "the Open Motion Planning Library (RRT-Connect in joint "
     "space)"),
    ("drake-diffik, drake-trajopt", r"\bdrake-diffik\b|\bdrake-trajopt\b", "Drake's "
     "differential inverse kinematics servoing the field's path, and Drake's kinematic "
     "trajectory optimisation planned before the run: the baselines"),
    ("trajopt-guided, ompl-guided", r"\b(trajopt|ompl)-guided\b", "the OCA-IK following a "
     "plan of Drake's trajectory optimisation or of OMPL"),
    ("information=sensed, nominal", r"\binformation=", "what every planner knows of the "
     "world: the true, perturbed arm as the sensors see it, or the nominal arm and the "
     "obstacle map"),
    ("[lo-hi %]", r"\[\d+-\d+ %\]", "the 95 % Wilson score interval of a share of runs"),
    ("eq78, eq79", r"\beq7[89]\b", "the dissertation's disturbances of eq. 78 (single link) "
     "and eq. 79 (case study)"),
    ("Fig., eq., ch.", r"\bFig\. ", "the dissertation's figures, equations and chapters "
     "(Roman numerals)"),
    ("units", r"\bmm\b", "mm, deg, s; N (newton) on the extensions, N m on the revolutes; "
     "L (litre) for volumes; Hz"),
)


def _text(page: str) -> str:
    """A page's words: no markup, style or embedded images."""
    page = re.sub(r"<style>.*?</style>|data:image/png;base64,[A-Za-z0-9+/=]*", "", page,
                  flags=re.S)
    return html.unescape(re.sub(r"<[^>]+>", " ", page))


def glossary(page: str) -> list[tuple[str, str]]:
    """The entries of GLOSSARY whose pattern occurs in the page's text."""
    text = _text(page)
    return [(term, meaning) for term, pattern, meaning in GLOSSARY if re.search(pattern, text)]


LONG_TABLE = 50  # rows: a longer table is folded (e.g. every failure of the suite)
WIDE_TABLE = 8  # columns: a wider table gets the small font


def _md_to_html(text: str) -> str:
    """The markdown the commands write: headings, tables, bullets (an indented line
    continues one), paragraphs."""
    out, table, para, items = [], [], [], []

    def inline(s):
        s = html.escape(s).replace(" +- ", " ± ")
        s = re.sub(r"(\d) %", "\\1\u00a0%", s)  # a number and its % on one line
        s = re.sub(r"\b(\d[\d.]*e[-+]\d+)\b", r"<span class='nw'>\1</span>", s)  # 2.7e-17 too
        for mark, tag in (("**", "b"), ("`", "code"), ("*", "i")):
            parts = s.split(mark)
            if len(parts) % 2 == 0:  # an unpaired mark is a character (e.g. a product)
                continue
            s = "".join(p if i % 2 == 0 else f"<{tag}>{p}</{tag}>" for i, p in enumerate(parts))
        return s

    def flush(keep_items=False):
        if table:
            rows = [r for r in table if not set(r.replace("|", "").strip()) <= set("-: ")]
            cells = [[c.strip() for c in r.strip().strip("|").split("|")] for r in rows]
            wide = " class='wide'" if len(cells[0]) > WIDE_TABLE else ""
            body = (f"<div class='scroll'><table{wide}><tr>"
                    + "".join(f"<th>{inline(c)}</th>" for c in cells[0])
                    + "</tr>" + "".join("<tr>" + "".join(f"<td>{inline(c)}</td>" for c in r)
                                        + "</tr>" for r in cells[1:]) + "</table></div>")
            if len(cells) - 1 > LONG_TABLE:
                body = f"<details><summary>{len(cells) - 1} rows</summary>{body}</details>"
            out.append(body)
            table.clear()
        if para:
            out.append(f"<p>{inline(' '.join(para))}</p>")
            para.clear()
        if items and not keep_items:
            out.append("<ul>" + "".join(f"<li>{inline(i)}</li>" for i in items) + "</ul>")
            items.clear()

    for line in text.splitlines():
        s = line.strip()
        if s.startswith("|"):
            if para or items:
                flush()
            table.append(s)
            continue
        if table:
            flush()
        if not s:
            flush(keep_items=True)
        elif s.startswith("#"):
            flush()
            level = min(len(s) - len(s.lstrip("#")) + 2, 6)
            out.append(f"<h{level}>{inline(s.lstrip('#').strip())}</h{level}>")
        elif s.startswith("- "):
            flush(keep_items=True)
            items.append(s[2:])
        elif items and line[:1].isspace() and not para:
            items[-1] += " " + s
        else:
            if items:
                flush()
            para.append(s)
    flush()
    return "\n".join(out)


# fits a 1280 px window: a measure of 1200 px, tables that wrap, a smaller font for wide
# ones, and a scroll bar inside a table's own box as the last resort
CSS = """body{font-family:system-ui,sans-serif;max-width:1200px;margin:1.5em auto;padding:0 1em;
color:#222;line-height:1.4}h1{margin:0 0 .4em}.intro{max-width:62em}
nav ol{columns:2;column-gap:2.5em;margin:.3em 0 1em;padding-left:1.6em}nav li{break-inside:avoid;
margin:.15em 0}.scroll{max-width:100%;overflow-x:auto}table{border-collapse:collapse;
margin:.6em 0;font-size:.85em}table.wide{font-size:.72em}table.verdicts{width:100%}
td,th{border:1px solid #ccc;padding:2px 6px;text-align:left;vertical-align:top;
overflow-wrap:break-word}th{background:#f2f2f2}img{max-width:100%;height:auto;border:1px solid
#ddd;margin:.3em 0}figure{margin:.8em 0}figcaption{font-size:.85em;color:#555}
.nw{white-space:nowrap}.verdict{font-weight:bold}.holds{color:#176b2c}.refuted{color:#a31515}
.other{color:#8a5a00}
code,pre{background:#f6f6f6;padding:0 3px}td code{background:none;padding:0}
code{overflow-wrap:break-word}
section{border-top:2px solid #444;margin-top:2em}details{margin:.5em 0}
dl.glossary{display:grid;grid-template-columns:max-content 1fr;gap:.25em 1.2em}
dl.glossary dt{font-weight:bold}dl.glossary dd{margin:0}"""


def _verdict_class(v: str) -> str:
    return "holds" if v == "holds" else "refuted" if v == "refuted" else "other"


def render_html(results: list[dict], quick: bool, seconds: float, command: str,
                left_out: list[tuple[str, str, str]] = ()) -> str:
    """One page: what it is and its contents on the first screen, the verdict table, then
    per experiment the dissertation's statement, our figures and table, the verdicts and the
    command; the abbreviations it uses last. `command` regenerates the page; `left_out`:
    (key, title, why) of experiments that did not run."""
    e = html.escape
    badge = lambda v: f"<span class='verdict {_verdict_class(v)}'>{e(v)}</span>"
    note = ("Quick smoke run: small sizes, so some verdicts read &quot;not resolved&quot;. "
            if quick else "")
    intro = (f"<p class='intro'>This page reruns every experiment behind a verdict on the "
             f"claims of H. Yi's dissertation, <i>Design, control and motion planning for a "
             f"novel modular extendable robotic manipulator</i> (Texas A&amp;M, 2012), on this "
             f"package's Drake model of its arm. For each of the dissertation's figures and "
             f"tables it gives what the dissertation says, our figure or table, the verdict "
             f"({', '.join(badge(v) for v in VERDICTS)}) and the command that regenerates "
             f"the evidence; the verdicts first, in one table. {note}{len(results)} "
             f"experiments in {seconds:.0f} s. Regenerate the page, from the repository's "
             f"root: <code>{e(command)}</code></p>")
    toc = ["<li><a href='#verdicts'>Verdicts</a>: every claim in a line</li>"]
    toc += [f"<li><a href='#{r['key']}'>{e(r['title'])}</a>: "
            + ", ".join(badge(f["verdict"]) for f in r["findings"]) + "</li>" for r in results]
    toc += [f"<li>{e(title)}: left out ({e(why)})</li>" for _, title, why in left_out]
    toc.append("<li><a href='#glossary'>Abbreviations</a></li>")
    head = (f"<!doctype html><html><head><meta charset='utf-8'><title>emrm report"
            f"{' (quick)' if quick else ''}: the dissertation's results, regenerated</title>"
            f"<style>{CSS}</style></head><body>"
            f"<h1>The dissertation's results, regenerated</h1>{intro}"
            f"<nav><b>Contents</b><ol>{''.join(toc)}</ol></nav>")
    rows = "".join(
        f"<tr><td>{e(f['claim'])}</td><td>{badge(f['verdict'])}</td><td>{e(f['evidence'])}"
        f"</td><td><a href='#{r['key']}'>{e(r['key'])}</a></td></tr>"
        for r in results for f in r["findings"])
    parts = [head, "<h2 id='verdicts'>Verdicts</h2><div class='scroll'><table class='verdicts'>"
             "<tr><th>the dissertation says</th><th>verdict</th><th>evidence</th>"
             "<th>experiment</th></tr>" + rows + "</table></div>"]
    for r in results:
        figs = "".join(f"<figure><img alt='{e(name)}' src='data:image/png;base64,{data}'>"
                       f"<figcaption>{e(name)}</figcaption></figure>"
                       for name, data in r["figures"])
        table = (f"<details open><summary>{e(r['table_name'])}</summary>"
                 f"{_md_to_html(r['table'])}</details>" if r["table"] else "")
        verdicts = "".join(f"<li>{badge(f['verdict'])}: {e(f['claim'])}. {e(f['evidence'])}</li>"
                           for f in r["findings"])
        parts.append(f"<section id='{r['key']}'><h2>{e(r['title'])}</h2>"
                     f"<p><b>The dissertation:</b> {e(r['dissertation_says'])}.</p>"
                     f"<ul>{verdicts}</ul>"
                     f"<p><b>Regenerate:</b> <code>{e(r['command'])}</code> "
                     f"({r['seconds']:.0f} s)</p>{figs}{table}</section>")
    entries = "".join(f"<dt>{e(term)}</dt><dd>{e(meaning)}</dd>"
                      for term, meaning in glossary("\n".join(parts)))
    parts.append(f"<section id='glossary'><h2>Abbreviations</h2><dl class='glossary'>{entries}"
                 "</dl></section></body></html>")
    return "\n".join(parts)


def findings_table(findings: list[dict]) -> str:
    """The README's findings table, from findings.json."""
    lines = ["| the dissertation says | verdict | evidence |", "|---|---|---|"]
    for f in findings:
        lines.append(f"| {f['claim']} | **{f['verdict']}** | {f['evidence']} |")
    return "\n".join(lines)


# --------------------------------------------------------------------------- command


def _check_findings_path(path: Path) -> None:
    """Before any experiment: a .json file in an existing, writable directory."""
    check_out_file(path, "--findings", (".json",))


@writes_run_directory
def _report(args) -> int:
    out = args.work
    if args.findings is not None:
        _check_findings_path(args.findings)
        out_dir = args.out.resolve()
        if out_dir == args.findings.resolve().parent or out_dir in args.findings.resolve().parents:
            raise UsageError("--findings must lie outside --out (the run replaces --out whole)")
    start = time.monotonic()
    mode = "quick" if args.quick else "full"
    report_command = "emrm " + shlex.join(
        ["report", "--out", str(args.out)] + (["--quick"] if args.quick else [])
        + (["--findings", str(args.findings)] if args.findings is not None else []))
    results, findings, left_out = [], [], []
    for i, ex in enumerate(EXPERIMENTS, start=1):
        missing = [p for p in ex.needs if not Path(p).exists()]
        if missing:
            why = f"{missing[0]} is not here: run the report from a clone of the repository"
            print(f"[{i}/{len(EXPERIMENTS)}] {ex.key}: left out ({why})", flush=True)
            left_out.append((ex.key, ex.title, why))
            continue
        final = args.out / ex.key  # the command is given (and prints) the final location,
        # which stands for `target`, where it is written while the report is
        # (runtime.files.location)
        target = out / ex.key
        steps = [list(ex.quick if args.quick else ex.full) + ["--out", str(final)]]
        steps += [[a.replace("{out}", str(final)) for a in step] for step in ex.then]
        shown = " && ".join(f"emrm {shlex.join(step)}" for step in steps)
        print(f"[{i}/{len(EXPERIMENTS)}] {ex.key}: {shown}", flush=True)
        t0 = time.monotonic()
        for step in steps:
            code = args.emrm(step)
            if code != 0:
                raise UsageError(f"{ex.key}: `emrm {shlex.join(step)}` exited with {code}; "
                                 "no report written")
        found = [f.__dict__ for f in ex.findings(target)]
        seconds = time.monotonic() - t0
        print(f"[{i}/{len(EXPERIMENTS)}] {ex.key}: {seconds:.0f} s; "
              + "; ".join(f"{f['key']} {f['verdict']}" for f in found), flush=True)
        figures = [(str(final / name), base64.b64encode((target / name).read_bytes()).decode())
                   for name in ex.figures if (target / name).exists()]
        table = (target / ex.table).read_text() if ex.table and (target / ex.table).exists() else ""
        results.append({"key": ex.key, "title": ex.title, "dissertation_says": ex.dissertation_says,
                        "command": shown, "seconds": seconds, "findings": found,
                        "figures": figures, "table": table,
                        "table_name": str(final / ex.table) if ex.table else None})
        findings += [dict(f, experiment=ex.key, command=shown) for f in found]
    total = time.monotonic() - start
    files.write_json(out / "findings.json", {"mode": mode, "seconds": total,
                                             "command": report_command, "findings": findings})
    files.write_text(out / "report.html", render_html(results, args.quick, total, report_command,
                                                       left_out))
    files.write_text(out / "findings.md", findings_table(findings) + "\n")
    if args.findings is not None:
        files.write_json(args.findings, {"mode": mode, "command": report_command,
                                         "findings": findings})
    print(f"report: {len(findings)} verdicts from {len(EXPERIMENTS)} experiments in "
          f"{total:.0f} s; wrote {args.out / 'report.html'}")
    return 0


def register(sub) -> None:
    p = sub.add_parser("report", help="rerun every experiment behind a verdict on the "
                                      "dissertation and write DIR/report.html and "
                                      "DIR/findings.json")
    p.add_argument("--quick", action="store_true",
                   help="small sizes: a smoke run of about a minute (verdicts may be 'not "
                        "resolved')")
    p.add_argument("--findings", type=Path, default=None, metavar="FILE",
                   help="also write the findings (without timings) to FILE: docs/findings.json, "
                        "which the README's findings table must match")
    add_out_arg(p, "runs/report")
    p.set_defaults(run=_report)
