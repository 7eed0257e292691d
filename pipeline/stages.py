"""The steps of a fabricate run, in order. Each takes the `Job`, runs one stage (a pure function
from its module), records its figures in the report and writes its files into the job folder.
"""
from __future__ import annotations

from .chain import Job


def surface_step(job: Job) -> None:
    from .surfaces import surface_stage
    with job.stage("surface") as note:
        result = surface_stage(job.cfg)
        job.artifacts["surface"] = result
        surf = result.surface
        job.report["surface"] = {"name": surf.name, "kind": job.cfg.surface.kind,
                                 "area_mm2": result.area_mm2, "bbox_diag_mm": result.bbox_diag_mm}
        f = result.fairing
        job.report["fairing"] = None if f is None else {
            "lambda_f": f.lambda_f, "e_d_ave_pct": f.e_d_ave_pct, "e_d_max_pct": f.e_d_max_pct}
        faired = "" if f is None else (f", faired lambda_f={f.lambda_f:g}: E_D ave {f.e_d_ave_pct:.3g} %"
                                       f" max {f.e_d_max_pct:.3g} %")
        note["summary"] = (f"{surf.name}: area {result.area_mm2:.5g} mm2, "
                           f"bbox diagonal {result.bbox_diag_mm:.4g} mm{faired}")
    if job.cfg.output.plots:
        with job.stage("plot") as note:
            from .plots import plot_surface
            plot_surface(result.surface, job.path("surface.png"))
            note["summary"] = "surface.png"


STEPS = [surface_step]
