"""The fabricate command end to end: what a user runs, what they get, and how bad input fails."""
import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def fabricate(*args, cwd=ROOT):
    return subprocess.run([sys.executable, "-m", "pipeline.cli", "fabricate", *map(str, args)],
                          cwd=cwd, capture_output=True, text=True, timeout=600)


def test_surface_only_config_runs_and_writes_report(tmp_path):
    cfg = tmp_path / "egg.yaml"
    cfg.write_text("surface: {kind: ellipsoid, a: 80, b: 60, c: 40}\n")
    out = tmp_path / "run"
    result = fabricate(cfg, "--out", out)
    assert result.returncode == 0, result.stderr
    report = json.loads((out / "report.json").read_text())
    assert report["surface"]["name"] == "ellipsoid"
    assert report["surface"]["area_mm2"] == pytest.approx(44_618.31, rel=1e-4)  # closed form, elliptic integrals
    assert report["surface"]["bbox_diag_mm"] == pytest.approx(2 * (80**2 + 60**2 + 40**2) ** 0.5, rel=1e-3)
    assert report["fairing"] is None
    assert set(report["timings_s"]) >= {"surface"}
    assert (out / "surface.png").stat().st_size > 10_000
    for stage in ("surface", "net", "patches", "unfold", "strips", "nesting", "toolpath"):
        assert stage in report["timings_s"]
        assert any(line.startswith(stage) for line in result.stderr.splitlines())  # one line each
    assert report["patches"]["count"] == sum(report["patches"]["by_sides"].values()) > 0
    assert report["nesting"]["sheets"] >= 1 and report["toolpath"]["cut_length_mm"] > 0
    for name in ("report.html", "net.json", "net.png", "patches.json", "errors.png", "strips_max.png", "strips_min.png",
                 "assembly.svg", "assembled.ply", "sheets/sheet_01.svg", "sheets/sheet_01.dxf",
                 "sheets/sheet_01.hpgl"):
        assert (out / name).stat().st_size > 0, name
    assert not list(out.rglob("*.tmp")) and not Path(f"{out}.failed").exists()


def test_quiet_prints_nothing(tmp_path):
    cfg = tmp_path / "egg.yaml"
    cfg.write_text("surface: {kind: ellipsoid, a: 80, b: 60, c: 40}\noutput: {plots: false}\n")
    result = fabricate(cfg, "--out", tmp_path / "run", "-q", "--until", "net")
    assert result.returncode == 0 and result.stderr == ""


def test_bad_config_exits_2_with_one_line_and_no_output(tmp_path):
    cfg = tmp_path / "x.yaml"
    cfg.write_text("surface: {kind: ellipsoid, a: -3, b: 60, c: 40}\n")
    out = tmp_path / "run"
    result = fabricate(cfg, "--out", out)
    assert result.returncode == 2
    assert result.stderr.strip().splitlines() == [f"error: {cfg}: surface.a: must be > 0, got -3"]
    assert "Traceback" not in result.stderr
    assert not out.exists() and not Path(f"{out}.failed").exists()


def test_failed_run_keeps_previous_output_and_marks_partial(tmp_path):
    good = tmp_path / "job.yaml"
    good.write_text("surface: {kind: ellipsoid, a: 80, b: 60, c: 40}\noutput: {plots: false}\n")
    out = tmp_path / "run"
    assert fabricate(good, "--out", out, "--until", "surface").returncode == 0
    before = (out / "report.json").read_text()
    # a closed surface cannot be faired into an open patch: the surface stage fails after validation
    good.write_text("surface: {kind: ellipsoid, a: 80, b: 60, c: 40}\nfairing: {lambda_f: 0.1}\n")
    result = fabricate(good, "--out", out)
    assert result.returncode == 2 and "Traceback" not in result.stderr
    assert "fairing" in result.stderr
    assert (out / "report.json").read_text() == before
    assert (Path(f"{out}.failed") / "error.txt").exists()


def test_grid_input_is_faired_and_reported(tmp_path):
    import numpy as np
    x, y = np.meshgrid(np.linspace(-50, 50, 30), np.linspace(-40, 40, 25))
    grid = np.stack([x, y, 0.004 * x**2 + 0.006 * y**2], axis=-1)
    np.save(tmp_path / "dome.npy", grid)
    cfg = tmp_path / "dome.yaml"
    cfg.write_text("surface: {kind: grid, file: dome.npy}\nfairing: {lambda_f: 0.001, control_points: [10, 10]}\n"
                   "output: {plots: false}\n")
    result = fabricate(cfg, "--out", tmp_path / "run", "--until", "surface")
    assert result.returncode == 0, result.stderr
    report = json.loads((tmp_path / "run" / "report.json").read_text())
    assert report["fairing"]["lambda_f"] == 0.001
    assert 0 < report["fairing"]["e_d_max_pct"] < 0.5
    assert report["surface"]["name"] == "dome"


def test_config_command_prints_defaults():
    result = subprocess.run([sys.executable, "-m", "pipeline.cli", "config", "ellipsoid.yaml"],
                            cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    assert "rows:" in result.stdout and "max_iterations:" in result.stdout


def test_step_names_match_the_chain():
    from pipeline.cli import STEP_NAMES
    from pipeline.stages import STEPS
    assert tuple(STEPS) == STEP_NAMES
