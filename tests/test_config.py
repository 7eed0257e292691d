"""Job configs: defaults, and one clear line per problem for broken ones."""
from pathlib import Path

import pytest

from pipeline.config import CONFIGS_DIR, JobConfig, load_config
from pipeline.errors import ConfigError


def write(tmp_path: Path, text: str, name: str = "job.yaml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def problems(path: Path) -> list[str]:
    with pytest.raises(ConfigError) as info:
        load_config(path)
    assert info.value.exit_code == 2
    return info.value.problems


def test_surface_only_config_gets_every_default(tmp_path):
    cfg, _ = load_config(write(tmp_path, "surface: {kind: ellipsoid, a: 80, b: 60, c: 40}\n"))
    assert cfg.net.rows >= 1 and cfg.strips.mode == "two_layer" and cfg.fairing.lambda_f is None
    assert not cfg.fairing_enabled


@pytest.mark.parametrize("name", sorted(p.name for p in CONFIGS_DIR.glob("*.yaml")))
def test_shipped_job_configs_are_valid(name):
    cfg, path = load_config(name)
    assert isinstance(cfg, JobConfig) and path.name == name


def test_name_resolves_into_configs_folder():
    _, path = load_config("ellipsoid.yaml")
    assert path == CONFIGS_DIR / "ellipsoid.yaml"


def test_bad_value_names_file_field_and_bound(tmp_path):
    lines = problems(write(tmp_path, "surface: {kind: ellipsoid, a: -3, b: 60, c: 40}\n", "x.yaml"))
    assert len(lines) == 1 and lines[0].endswith("x.yaml: surface.a: must be > 0, got -3")


def test_one_line_per_problem(tmp_path):
    lines = problems(write(tmp_path, "surface: {kind: ellipsoid, a: 1, b: x, c: 0}\nnet: {rows: 0}\n"))
    assert len(lines) == 3
    assert any("surface.b: must be a number, got 'x'" in line for line in lines)
    assert any("surface.c: must be > 0, got 0" in line for line in lines)
    assert any("net.rows: must be >= 1, got 0" in line for line in lines)


def test_missing_field(tmp_path):
    (line,) = problems(write(tmp_path, "surface: {kind: ellipsoid, a: 1, b: 2}\n"))
    assert "surface.c: required field is missing" in line


def test_missing_surface_section(tmp_path):
    (line,) = problems(write(tmp_path, "net: {rows: 3}\n"))
    assert "surface: required field is missing" in line


def test_unknown_key(tmp_path):
    (line,) = problems(write(tmp_path, "surface: {kind: ellipsoid, a: 1, b: 2, c: 3}\nnett: {}\n"))
    assert "nett: unknown key" in line


def test_unknown_nested_key(tmp_path):
    (line,) = problems(write(tmp_path, "surface: {kind: ellipsoid, a: 1, b: 2, c: 3}\nnet: {rowz: 3}\n"))
    assert "net.rowz: unknown key" in line


def test_wrong_type(tmp_path):
    (line,) = problems(write(tmp_path, "surface: {kind: ellipsoid, a: 1, b: 2, c: 3}\nnet: {rows: many}\n"))
    assert "net.rows: must be an integer, got 'many'" in line


def test_bad_enum_lists_choices(tmp_path):
    (line,) = problems(write(tmp_path, "surface: {kind: ellipsoid, a: 1, b: 2, c: 3}\nstrips: {mode: wovn}\n"))
    assert "strips.mode: must be one of 'two_layer' or 'woven', got 'wovn'" in line


def test_bad_surface_kind_lists_kinds(tmp_path):
    (line,) = problems(write(tmp_path, "surface: {kind: torus}\n"))
    assert "surface: kind must be one of" in line and "'ellipsoid'" in line and "'torus'" in line


def test_unreadable_yaml(tmp_path):
    (line,) = problems(write(tmp_path, "surface: [kind: ellipsoid\n"))
    assert "not valid YAML" in line and "line" in line


def test_yaml_that_is_not_a_mapping(tmp_path):
    (line,) = problems(write(tmp_path, "- just\n- a list\n"))
    assert "expected a mapping" in line


def test_missing_referenced_file(tmp_path):
    (line,) = problems(write(tmp_path, "surface: {kind: bspline, file: nowhere.json}\n"))
    assert "surface.file: file not found: nowhere.json" in line


def test_referenced_file_relative_to_config(tmp_path):
    (tmp_path / "net.json").write_text("{}")
    cfg, _ = load_config(write(tmp_path, "surface: {kind: bspline, file: net.json}\n"))
    assert cfg.surface.file == (tmp_path / "net.json").resolve()


def test_missing_config_file():
    with pytest.raises(ConfigError, match="no such config"):
        load_config("does-not-exist.yaml")


def test_cyclide_must_be_a_ring(tmp_path):
    (line,) = problems(write(tmp_path, "surface: {kind: dupin_cyclide, a: 100, b: 95, mu: 10}\n"))
    assert "mu must lie in" in line


def test_hyperbolic_paraboloid_boundaries(tmp_path):
    cfg, _ = load_config(write(tmp_path, "surface: {kind: hyperbolic_paraboloid, c: 100, half_width: 50}\n"))
    assert (cfg.surface.boundary, cfg.surface.half_width, cfg.surface.a_half) == ("rulings", 50, None)
    cfg, _ = load_config(write(tmp_path, "surface: {kind: hyperbolic_paraboloid, c: 100, boundary: principal, "
                                         "a_half: 0.875, b_half: 0.5}\n"))
    assert (cfg.surface.boundary, cfg.surface.a_half, cfg.surface.b_half, cfg.surface.half_width) == (
        "principal", 0.875, 0.5, None)


@pytest.mark.parametrize("fields, want", [
    ("half_width: 100, a_half: 1", "surface.a_half: belongs to boundary: principal, not rulings; "
                                   "remove it or set boundary: principal"),
    ("boundary: principal, a_half: 1, b_half: 1, half_width: 100",
     "surface.half_width: belongs to boundary: rulings, not principal"),
    ("boundary: principal, a_half: 1", "surface: b_half is required with boundary: principal"),
    ("a_half: 1, b_half: 1", "surface.a_half: belongs to boundary: principal"),
    ("", "surface: half_width is required with boundary: rulings"),
    ("boundary: principal, a_half: 0, b_half: 1", "surface.a_half: must be > 0, got 0"),
    ("boundary: principled, a_half: 1, b_half: 1", "surface.boundary: must be one of 'rulings' or 'principal'"),
])
def test_hyperbolic_paraboloid_boundary_fields(tmp_path, fields, want):
    text = "surface: {kind: hyperbolic_paraboloid, c: 100" + (", " + fields if fields else "") + "}\n"
    lines = problems(write(tmp_path, text))
    assert any(want in line for line in lines), lines
    if "required" in want or "principled" in want:
        assert len(lines) == 1, lines
