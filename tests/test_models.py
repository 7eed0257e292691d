"""The engineering models of the paper's table 2 through the chain up to unfold.

Each model runs surface -> net -> patches -> flatten -> unfold on its shipped config in
`configs/` (the calls of `pipeline.stages`), once per module. Required of every one: no patch
fails to unfold, the patches tile the surface (their areas add up to the surface's within
0.1 %), and the figures are no worse than the paper's table 2 (E_Ang ave and max in degrees,
E_Area in per cent) at a patch count within 10 % of the paper's. The ship hull is not in the
table (paper Fig. 2 only): it must unfold and tile, nothing more. `hood_from_step` is the hood
read from STEP (CAD import), held to the hood's figures.
"""
from __future__ import annotations

import pytest

from pipeline.config import load_config
from pipeline.flatten import flatten_edges
from pipeline.patches import build_patches
from pipeline.surfaces import surface_stage
from pipeline.tracing import build_net
from pipeline.unfold import unfold

# paper, table 2: patches, E_Ang ave [deg], E_Ang max [deg], E_Area [%]
PAPER = {
    "hood": (118, 0.399, 2.95, 0.664),
    "front_wheelhouse": (73, 0.540, 2.11, 0.928),
    "rear_wheelhouse": (58, 0.418, 2.63, 0.906),
    "roof": (100, 0.362, 3.47, 1.13),
    "bullet_train": (177, 0.665, 3.70, 0.666),
}
PAPER["hood_from_step"] = PAPER["hood"]     # the same hood, read from a STEP file
MODELS = list(PAPER) + ["ship_hull"]


@pytest.fixture(scope="module")
def chain():
    """name -> {"area_mm2", "patches", "quads"}, each model run once for the module."""
    runs: dict = {}

    def get(name: str) -> dict:
        if name not in runs:
            cfg, _ = load_config(f"{name}.yaml")
            surf = surface_stage(cfg)
            net = build_net(surf.surface, cfg.net)
            patches = build_patches(surf.surface, net)
            flat = flatten_edges(surf.surface, patches.unique_edges())
            quads = unfold(patches.patches, flat, max_iterations=cfg.unfold.max_iterations,
                           tolerance=cfg.unfold.tolerance, on_failure="report")
            runs[name] = {"area_mm2": surf.area_mm2, "patches": patches, "quads": quads}
        return runs[name]

    return get


def _figures(r) -> str:
    q, p = r["quads"], r["patches"]
    return (f"{len(p)} patches {p.by_sides}: E_Ang ave {q.e_ang_ave_deg:.4f}, max "
            f"{q.e_ang_max_deg:.4f} deg, E_Area {q.e_area_pct:.4f} %, failures {q.failures}")


@pytest.mark.parametrize("name", MODELS)
def test_every_patch_unfolds(chain, name):
    r = chain(name)
    assert not r["quads"].failures, _figures(r)
    assert r["quads"].converged.all()


@pytest.mark.parametrize("name", MODELS)
def test_patches_tile_the_surface(chain, name):
    r = chain(name)
    coverage = r["patches"].area_3d_mm2 / r["area_mm2"] - 1.0
    assert abs(coverage) < 1e-3, f"{name}: patches cover {100 * (1 + coverage):.4f} % of the surface"
    assert not r["patches"].dropped_lines


@pytest.mark.parametrize("name", list(PAPER))
def test_figures_no_worse_than_table_2(chain, name):
    count, ave, worst, area = PAPER[name]
    r = chain(name)
    q = r["quads"]
    assert abs(len(r["patches"]) - count) <= 0.10 * count, _figures(r)
    assert q.e_ang_ave_deg <= ave, _figures(r)
    assert q.e_ang_max_deg <= worst, _figures(r)
    assert q.e_area_pct <= area, _figures(r)
