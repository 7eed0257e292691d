"""Make the engineering models of the paper's Fig. 19 (and the ship hull of Fig. 2) as
B-spline control nets in configs/surfaces/*.json.

    .venv/bin/python tools/make_surface_models.py [--out configs/surfaces] [--preview /tmp/models]

Units: mm. Axes as in car design (SAE): x rearward, y to the right, z up; the patches are
oriented so that r_u x r_v points out of the body (up for the hood and roof, outboard for the
fender panels, out of the train nose and the hull).

Every model is first written as a closed-form shape F(s, t), (s, t) in [0, 1]^2, then fitted by
a bicubic B-spline with 10-14 control points per direction (the fairing fit of eq. 1 with a
tiny lambda_f). The script is deterministic: the same run writes the same files. It prints,
per model, the size, the fit error, and curvature checks the tracing stage relies on:
K > 0 everywhere (no saddles mixed with domes), principal curvatures well apart
(no umbilics: min |k1 - k2| / max(|k1|, |k2|)), and the spread of the curvature.
"""
from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from pipeline.fairing import fit_control_points, sample_grid  # noqa: E402
from pipeline.geometry.bspline import BSplineSurface, save_control_net  # noqa: E402

Shape = Callable[[np.ndarray, np.ndarray], np.ndarray]  # (s, t) arrays -> (..., 3) mm


@dataclass(frozen=True)
class Model:
    name: str
    description: str
    shape: Shape
    control_points: tuple[int, int]  # (along u = s, along v = t)
    outward: tuple[float, float, float]  # the side r_u x r_v must face at the patch centre


# ---------------------------------------------------------------- shapes

def hood(s, t):
    """Car bonnet, 1.5 m long (x, front edge at x ~ 0) and 1.15-1.28 m wide (y). Transverse
    crown dropping 110 mm to the sides at the front, 60 mm at the back; the centre line rises
    ~200 mm to the windscreen with a slight convex curve (R 9 m) and the front 330 mm rolled
    down a further 30 mm. The transverse curvature dominates everywhere: no umbilics."""
    eta = 2 * t - 1
    length = 1500.0
    x = length * s - 40.0 * (1 - eta ** 2) * (1 - s) ** 2  # front edge bowed forward in plan
    half_width = 575.0 + 65.0 * s
    y = eta * half_width
    crown = 110.0 - 50.0 * s
    z = 0.22 * x - x ** 2 / (2 * 9000.0) - 30.0 * np.exp(-x / 330.0) - crown * eta ** 2
    return np.stack([x, y, z], axis=-1)


def roof(s, t):
    """Car roof, 1.4 m long and ~1.2 m wide: gentle transverse crown (45 mm), stronger
    longitudinal curve (R 2.2 m) falling more towards the rear window."""
    eta = 2 * t - 1
    length = 1400.0
    x = length * s
    half_width = 560.0 + 30.0 * (1 - (2 * s - 1) ** 2) + 15.0 * s
    y = eta * half_width
    xc = 0.4 * length
    z = -(x - xc) ** 2 / (2 * 2200.0) - 25.0 * (x / length) ** 3 - 45.0 * eta ** 2 * (1 + 0.15 * s)
    return np.stack([x, y, z], axis=-1)


def _fender(s, t, *, theta_front, theta_rear, r_in, band_front, band_rear, lip, slope0, slope1):
    """Left-side fender panel around a wheel arch (wheel axis = y axis, centre at the origin):
    s runs around the arch from front (-theta_front from the top) to rear, t from the arch lip
    outwards. The lip stands out most (y = -lip, outboard = -y) and the panel turns inboard with
    a slope rising from slope0 to slope1 across the band: convex in both directions."""
    theta = np.radians(-theta_front + (theta_front + theta_rear) * s)
    a = theta / np.radians(max(theta_front, theta_rear))
    inner = r_in + 12.0 * a ** 2  # the arch is slightly wider than round at its ends
    band = band_front + (band_rear - band_front) * s
    d = band * t
    rho = inner + d
    # slope of y against the radius grows linearly: y' = slope0 + (slope1 - slope0) d / band
    inboard = slope0 * d + (slope1 - slope0) * d ** 2 / (2 * band)
    flare = lip + 20.0 * np.cos(theta)  # most flare over the top of the wheel
    x, z = rho * np.sin(theta), rho * np.cos(theta)
    y = -(flare - inboard)
    return np.stack([x, y, z], axis=-1)


def front_wheelhouse(s, t):
    """Front fender around the front wheel arch: arch radius ~370 mm, a band 200-260 mm wide
    reaching 75 deg ahead of and 80 deg behind the top of the wheel."""
    return _fender(s, t, theta_front=75.0, theta_rear=80.0, r_in=370.0, band_front=200.0,
                   band_rear=260.0, lip=880.0, slope0=0.15, slope1=0.65)


def rear_wheelhouse(s, t):
    """Rear quarter panel around the rear wheel arch: arch radius ~385 mm, the band widening
    towards the rear (220-330 mm) and sweeping up to 100 deg behind the top (the rear hip)."""
    return _fender(s, t, theta_front=65.0, theta_rear=100.0, r_in=385.0, band_front=220.0,
                   band_rear=330.0, lip=890.0, slope0=0.12, slope1=0.55)


def bullet_train(s, t):
    """Upper half of a Shinkansen-style nose, 9 m long (x from the tip), 3.38 m wide and
    3.6 m above the rail at the full section. The patch starts 500 mm behind the ideal tip
    (a blunt front 1.24 m wide and 0.31 m high) so no edge is degenerate. The nose reaches
    its full width well before its full height, so it is flat and wide near the front (the
    "duck bill"); the curvature grows strongly towards the tip (radii down to ~170 mm)."""
    length, half_width, height, base = 9000.0, 1690.0, 2300.0, 1300.0
    s0 = 500.0 / length
    sig = s0 + (1 - s0) * s
    width = half_width * (1 - (1 - sig) ** 2) ** 0.45  # full width well before full height
    rise = height * (1 - (1 - sig) ** 2) ** 0.9  # a long, low, gently rising bonnet
    phi = np.pi * (t - 0.5)  # -90 deg (left side) .. +90 deg (right side)
    x = length * sig
    y = width * np.sin(phi)
    z = base + rise * np.cos(phi) ** 1.0
    return np.stack([x, y, z], axis=-1)


def _hull_half_breadth(s):
    """Half-breadth at the sheer as a fraction of the maximum: 0.8 at the transom, 1 at 45 %
    of the length, 0.45 at the bow end; a concave cubic."""
    # c0 + c1 s + c2 s^2 + c3 s^3 with f(0) = 0.8, f(1) = 0.45, f(0.45) = 1, f'(0.45) = 0
    a = np.array([[1, 0, 0, 0], [1, 1, 1, 1], [1, .45, .45 ** 2, .45 ** 3], [0, 1, 2 * .45, 3 * .45 ** 2]])
    c = np.linalg.solve(a, [0.8, 0.45, 1.0, 0.0])
    return c[0] + c[1] * s + c[2] * s ** 2 + c[3] * s ** 3


def ship_hull(s, t):
    """Starboard side of a 12 m motor-yacht hull (x from the transom forward to a rounded bow
    end, y outboard, z up from the waterline): beam 4 m, keel 1.5 m below the waterline
    amidships rising to 0.55 m at the bow, sheer rising from 0.6 to 1.1 m. Sections are
    quarter ellipses from the keel (with 8 deg deadrise) to a vertical topside."""
    length = 12000.0
    x = length * s
    b = 2000.0 * _hull_half_breadth(s)
    keel = -1500.0 + 950.0 * s ** 3 + 100.0 * (1 - s) ** 4
    sheer = 600.0 + 500.0 * s ** 2
    theta = 0.5 * np.pi * t
    y = b * np.sin(theta)
    z = keel + (sheer - keel) * (1 - np.cos(theta)) * 0.86 + np.tan(np.radians(8)) * y * 0.6
    return np.stack([length - x, y, z], axis=-1)  # x measured from the bow: car-like, rearward


MODELS = [
    Model("hood", "Car bonnet (hood), Fig. 19; 1.5 m x 1.2 m", hood, (12, 10), (0, 0, 1)),
    Model("front_wheelhouse", "Front fender panel around the wheel arch, Fig. 19",
          front_wheelhouse, (12, 8), (0, -1, 0)),
    Model("rear_wheelhouse", "Rear quarter panel around the wheel arch, Fig. 19",
          rear_wheelhouse, (13, 9), (0, -1, 0)),
    Model("roof", "Car roof, Fig. 19; 1.4 m x 1.2 m", roof, (10, 10), (0, 0, 1)),
    Model("bullet_train", "Upper half of a Shinkansen-style train nose, Fig. 19; 9 m long",
          bullet_train, (14, 11), (0, 0, 1)),
    Model("ship_hull", "Starboard side of a 12 m hull, Fig. 2", ship_hull, (14, 9), (0, 1, 0)),
]


# ---------------------------------------------------------------- fitting and checks

def build(model: Model, samples: int = 121) -> tuple[BSplineSurface, dict]:
    """Fit the closed-form shape with a bicubic B-spline; return it and its figures."""
    s, t = np.meshgrid(np.linspace(0, 1, samples), np.linspace(0, 1, samples))
    grid = model.shape(s, t)  # (n_v, n_u, 3): rows along t = v
    ctrl, ku, kv, _ = fit_control_points(grid, lambda_f=1e-6, control_points=model.control_points)
    surface = BSplineSurface(np.round(ctrl, 3), ku, kv, (3, 3), name=model.name)
    d = surface.evaluate([0.5], [0.5], order=1)
    if np.dot(np.cross(d.r_u[0], d.r_v[0]), model.outward) < 0:
        raise SystemExit(f"{model.name}: r_u x r_v points inwards; fix the shape's orientation")
    fitted = sample_grid(surface, (samples, samples))
    diag = np.linalg.norm(np.ptp(grid.reshape(-1, 3), axis=0))
    stats = curvature_stats(surface)
    stats.update(size_mm=np.round(np.ptp(grid.reshape(-1, 3), axis=0), 1).tolist(),
                 fit_max_pct=float(100 * np.linalg.norm(fitted - grid, axis=2).max() / diag),
                 area_m2=surface.area(128) / 1e6)
    return surface, stats


def principal_curvatures(surface, n: int = 81):
    """(k1, k2) signed (normal r_u x r_v), k1 >= k2, on an n x n grid, and the grid (u, v)."""
    uu, vv = np.meshgrid(np.linspace(0, 1, n), np.linspace(0, 1, n))
    d = surface.evaluate(uu.ravel(), vv.ravel(), order=2)
    nrm = np.cross(d.r_u, d.r_v)
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    dot = lambda a, b: np.einsum("ij,ij->i", a, b)  # noqa: E731
    e, f, g = dot(d.r_u, d.r_u), dot(d.r_u, d.r_v), dot(d.r_v, d.r_v)
    l, m, nn = dot(d.r_uu, nrm), dot(d.r_uv, nrm), dot(d.r_vv, nrm)
    det = e * g - f ** 2
    k_gauss = (l * nn - m ** 2) / det
    h = (e * nn - 2 * f * m + g * l) / (2 * det)
    root = np.sqrt(np.maximum(h ** 2 - k_gauss, 0))
    return (h + root).reshape(n, n), (h - root).reshape(n, n), uu, vv


def curvature_stats(surface) -> dict:
    k1, k2, _, _ = principal_curvatures(surface)
    kmax = np.maximum(np.abs(k1), np.abs(k2))
    return {"K_positive_pct": float(100 * np.mean(k1 * k2 > 0)),
            "umbilic_gap_min": float(np.min(np.abs(k1 - k2) / kmax)),
            "radius_min_mm": float(1 / kmax.max()),
            "radius_max_mm": float(1 / np.minimum(np.abs(k1), np.abs(k2)).min()),
            "kmax_spread": float(kmax.max() / kmax.min())}


# ---------------------------------------------------------------- previews

def render(surface: BSplineSurface, path: Path) -> None:
    """Shaded views (perspective, top, side, front) and a map of the umbilic gap."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import LightSource

    n = 70
    pts = sample_grid(surface, (n, n))
    x, y, z = pts[..., 0], pts[..., 1], pts[..., 2]
    ls = LightSource(azdeg=315, altdeg=45)
    fig = plt.figure(figsize=(18, 10))
    views = [("perspective", 25, -125), ("top (z)", 90, -90), ("side (y)", 0, -90), ("front (x)", 0, 180)]
    span = np.ptp(pts.reshape(-1, 3), axis=0)
    for k, (title, elev, azim) in enumerate(views):
        ax = fig.add_subplot(2, 3, k + 1 if k < 2 else k + 2, projection="3d")
        ax.plot_surface(x, y, z, color="#b0c4de", lightsource=ls, shade=True, rstride=1, cstride=1,
                        linewidth=0, antialiased=True)
        for i in range(0, n, 7):
            ax.plot(x[i], y[i], z[i], color="k", lw=0.3)
            ax.plot(x[:, i], y[:, i], z[:, i], color="k", lw=0.3)
        ax.set_box_aspect(tuple(span / span.max()))
        ax.view_init(elev=elev, azim=azim)
        ax.set_title(title)
        ax.set_xlabel("x")
        ax.set_ylabel("y")
        ax.set_zlabel("z")
    k1, k2, uu, vv = principal_curvatures(surface)
    gap = np.abs(k1 - k2) / np.maximum(np.abs(k1), np.abs(k2))
    ax = fig.add_subplot(2, 3, 3)
    im = ax.pcolormesh(uu, vv, gap, shading="auto", vmin=0, vmax=1, cmap="viridis")
    ax.set_title("|k1 - k2| / max|k|  (0 = umbilic)")
    ax.set_xlabel("u")
    ax.set_ylabel("v")
    fig.colorbar(im, ax=ax)
    ax = fig.add_subplot(2, 3, 6)
    im = ax.pcolormesh(uu, vv, np.log10(np.maximum(np.abs(k1), np.abs(k2))), shading="auto", cmap="magma")
    ax.set_title("log10 max |k| [1/mm]")
    fig.colorbar(im, ax=ax)
    fig.suptitle(f"{surface.name}: {span[0]:.0f} x {span[1]:.0f} x {span[2]:.0f} mm")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=72)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=ROOT / "configs" / "surfaces")
    parser.add_argument("--preview", type=Path, default=None, help="folder for shaded PNG previews")
    parser.add_argument("--only", nargs="*", default=None, help="model names to build")
    args = parser.parse_args(argv)
    for model in MODELS:
        if args.only and model.name not in args.only:
            continue
        surface, stats = build(model)
        save_control_net(surface, args.out / f"{model.name}.json", description=model.description)
        figures = ", ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in stats.items())
        print(f"{model.name}: {surface.shape[0]}x{surface.shape[1]} control points; {figures}")
        if args.preview:
            render(surface, args.preview / f"{model.name}.png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
