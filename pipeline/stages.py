"""The steps of a fabricate run, in order. Each takes the `Job`, runs one stage (a pure function
from its module), records its figures in the report and writes its files into the job folder.
"""
from __future__ import annotations

from .chain import Job
from .files import write_json


def surface_step(job: Job) -> None:
    from .surfaces import surface_stage
    with job.stage("surface") as note:
        result = surface_stage(job.cfg)
        job.artifacts["surface"] = result
        surf = result.surface
        job.report["surface"] = {"name": surf.name, "kind": job.cfg.surface.kind,
                                 "area_mm2": result.area_mm2, "bbox_diag_mm": result.bbox_diag_mm,
                                 "warnings": list(result.warnings)}
        f = result.fairing
        job.report["fairing"] = None if f is None else {
            "lambda_f": f.lambda_f, "e_d_ave_pct": f.e_d_ave_pct, "e_d_max_pct": f.e_d_max_pct}
        faired = "" if f is None else (f", faired lambda_f={f.lambda_f:g}: E_D ave {f.e_d_ave_pct:.3g} %"
                                       f" max {f.e_d_max_pct:.3g} %")
        note["summary"] = (f"{surf.name}: area {result.area_mm2:.5g} mm2, "
                           f"bbox diagonal {result.bbox_diag_mm:.4g} mm{faired}")
    for warning in result.warnings:
        job.console.info(f"  warning: {warning}")
    if job.cfg.output.plots:
        with job.stage("plot") as note:
            from .plots import plot_surface
            plot_surface(result.surface, job.path("surface.png"))
            note["summary"] = "surface.png"


def net_step(job: Job) -> None:
    from .net_plot import plot_net
    from .tracing import build_net
    surface = job.artifacts["surface"].surface
    with job.stage("net") as note:
        net = build_net(surface, job.cfg.net, console=job.console)
        job.artifacts["net"] = net
        counts = net.counts()
        job.report["net"] = {**counts, "closed": sum(1 for line in net.lines if line.closed),
                             "spacing": net.spacing()}
        write_json(job.path("net.json"), net.to_json())
        note["summary"] = (f"{counts['lines_max']} max + {counts['lines_min']} min lines of curvature, "
                           f"{counts['umbilics']} umbilics")
    if job.cfg.output.plots:
        plot_net(surface, net, job.path("net.png"))


def patches_step(job: Job) -> None:
    from .flatten import flatten_edges
    from .patches import build_patches
    surface = job.artifacts["surface"].surface
    with job.stage("patches") as note:
        patches = build_patches(surface, job.artifacts["net"])
        flat = flatten_edges(surface, patches.unique_edges())
        job.artifacts["patches"], job.artifacts["flat"] = patches, flat
        job.report["patches"] = {"count": len(patches), "by_sides": patches.by_sides,
                                 "vertices": patches.vertices, "euler": patches.euler,
                                 "area_3d_mm2": patches.area_3d_mm2,
                                 "coverage_error_pct": 100 * (patches.area_3d_mm2 / job.report["surface"]["area_mm2"] - 1),
                                 "warnings": list(patches.warnings)}
        sides = ", ".join(f"{n} {k}-sided" for k, n in sorted(patches.by_sides.items(), key=lambda kv: int(kv[0])))
        note["summary"] = f"{len(patches)} principal patches ({sides})"
    for warning in patches.warnings:
        job.console.info(f"  warning: {warning}")


def unfold_step(job: Job) -> None:
    from .patches_json import save_patches_json
    from .unfold import unfold
    surface, patches, flat = (job.artifacts[k] for k in ("surface", "patches", "flat"))
    surface = surface.surface
    with job.stage("unfold") as note:
        quads = unfold(patches.patches, flat, max_iterations=job.cfg.unfold.max_iterations,
                       tolerance=job.cfg.unfold.tolerance, on_failure="report")
        job.artifacts["quads"] = quads
        job.report["unfold"] = {"e_ang_ave_deg": quads.e_ang_ave_deg, "e_ang_max_deg": quads.e_ang_max_deg,
                                "e_area_pct": quads.e_area_pct, "e_area_abs_pct": quads.e_area_abs_pct,
                                "time_ms": quads.time_ms, "solve_ms": quads.solve_ms,
                                "newton_iterations_ave": quads.newton_iterations_ave,
                                "failures": [{"patch": pid, "reason": why} for pid, why in quads.failures]}
        save_patches_json(job.path("patches.json"), surface, patches.patches, flat=flat, quads=quads)
        note["summary"] = (f"E_Ang ave {quads.e_ang_ave_deg:.3f} deg, max {quads.e_ang_max_deg:.3f} deg, "
                           f"E_Area {quads.e_area_pct:.3f} % ({quads.time_ms:.2f} ms)")
    for pid, why in quads.failures:
        job.console.info(f"  patch {pid} not unfolded: {why}")
    if job.cfg.output.plots:
        from .errors_plot import plot_errors
        plot_errors(surface, patches, quads, job.path("errors.png"))


def strips_step(job: Job) -> None:
    from .strips import strips_stage, write_strips_files
    art = job.artifacts
    with job.stage("strips") as note:
        result = strips_stage(art["surface"].surface, art["patches"], art["quads"],
                              mode=job.cfg.strips.mode, material=job.cfg.material,
                              visible=job.cfg.strips.visible, flat=art["flat"])
        art["strips"] = result
        job.report["strips"] = result.report
        write_strips_files(result, job.path, plots=job.cfg.output.plots)
        rec = result.reconstruction
        twin = "" if rec is None else f"; reassembled E_D ave {rec.e_d_ave_pct:.3g} %, max {rec.e_d_max_pct:.3g} %"
        note["summary"] = (f"{len(result.max_strips)} max + {len(result.min_strips)} min strips "
                           f"({result.mode}, {result.material.name}), {len(result.parts)} parts{twin}")
    for warning in result.warnings:
        job.console.info(f"  warning: {warning}")


def nesting_step(job: Job) -> None:
    """Nest the parts on the machine's sheets and write each sheet's SVG, DXF and machine file.

    The one step that uses `machines/` (profiles and writers): it wires the two sides."""
    from machines.cutfiles import toolpath_of, write_sheet_files
    from machines.profiles import load_profile
    from .nesting import layout_summary, nest
    from .toolpath import toolpath_stats

    cfg, strips = job.cfg, job.artifacts["strips"]
    profile = load_profile(cfg.machine)
    sheet = (profile.bed.width_mm, profile.bed.height_mm) if cfg.nesting.sheet == "auto" else cfg.nesting.sheet
    with job.stage("nesting") as note:
        sheets = nest(list(strips.parts), sheet_size=tuple(sheet),
                      margin_mm=max(cfg.nesting.margin_mm, profile.bed.margin_mm),
                      gap_mm=cfg.nesting.gap_mm, allowed_rotations_deg=strips.material.allowed_rotations_deg,
                      time_budget_s=cfg.nesting.time_budget_s, seed=cfg.nesting.seed,
                      clearance_mm=max(profile.kerf_mm, profile.blade_offset_mm))
        job.artifacts["sheets"] = sheets
        job.report["nesting"] = {**layout_summary(sheets), "sheet_mm": list(sheet), "machine": profile.name}
        note["summary"] = (f"{len(strips.parts)} parts on {len(sheets)} sheets of {sheet[0]:g} x {sheet[1]:g} mm, "
                           f"utilisation {100 * job.report['nesting']['utilisation']:.1f} %")
    with job.stage("toolpath") as note:
        cut = travel = 0.0
        for sheet_ in sheets:
            toolpath = toolpath_of(sheet_, profile)
            stats = toolpath_stats(toolpath)
            cut += stats.cut_length_mm
            travel += stats.travel_mm
            write_sheet_files(toolpath, profile, job.staging, sheet_.index + 1)
        job.report["toolpath"] = {"cut_length_mm": cut, "travel_mm": travel, "dialect": profile.dialect}
        note["summary"] = f"cut {cut / 1000:.2f} m, travel {travel / 1000:.2f} m -> sheets/ ({profile.dialect})"


STEPS = {"surface": surface_step, "net": net_step, "patches": patches_step, "unfold": unfold_step,
         "strips": strips_step, "nesting": nesting_step}
