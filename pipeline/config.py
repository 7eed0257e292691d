"""The job config: pydantic models for every stage, loaded from YAML.

Lengths are in mm, angles in degrees. Every model forbids unknown keys and is frozen. A config
holding only a `surface:` section runs with the defaults of every other section.

Paths inside a config (`surface.file`, `material`, `machine`) are resolved against the config
file's folder first, then against the project's `configs/` folder.
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated, Any, Literal, Union

import yaml
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    ValidationInfo,
    field_validator,
    model_validator,
)

from .errors import ConfigError

PROJECT_ROOT = Path(__file__).resolve().parent.parent
CONFIGS_DIR = PROJECT_ROOT / "configs"


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


def _resolve_file(value: Path, info: ValidationInfo) -> Path:
    """Resolve a referenced file against the config's folder, then `configs/`; it must exist."""
    base = (info.context or {}).get("base_dir")
    candidates = [value] if value.is_absolute() else [
        *([Path(base) / value] if base else []), CONFIGS_DIR / value, Path.cwd() / value]
    for candidate in candidates:
        if candidate.is_file():
            return candidate.resolve()
    raise ValueError(f"file not found: {value}")


# ---------------------------------------------------------------- surface kinds

class EllipsoidConfig(_Model):
    """x^2/a^2 + y^2/b^2 + z^2/c^2 = 1, semi-axes in mm (a > b > c for four umbilics)."""
    kind: Literal["ellipsoid"]
    a: float = Field(gt=0)
    b: float = Field(gt=0)
    c: float = Field(gt=0)


class HyperbolicParaboloidConfig(_Model):
    """z = x y / c (c in mm) over one of two domains, chosen by `boundary`:

    "rulings" (default): the square |x|, |y| <= half_width (mm), bounded by straight rulings;
    "principal": |a| <= a_half, |b| <= b_half in the dimensionless principal parameters
    a, b = asinh(x/c) +- asinh(y/c), bounded by lines of curvature (paper Fig. 21).
    """
    kind: Literal["hyperbolic_paraboloid"]
    c: float = Field(gt=0, allow_inf_nan=False)
    boundary: Literal["rulings", "principal"] = "rulings"
    half_width: float | None = Field(default=None, gt=0, allow_inf_nan=False)
    a_half: float | None = Field(default=None, gt=0, allow_inf_nan=False)
    b_half: float | None = Field(default=None, gt=0, allow_inf_nan=False)

    @field_validator("half_width", "a_half", "b_half")
    @classmethod
    def _field_of_the_boundary(cls, value: float | None, info: ValidationInfo) -> float | None:
        boundary = info.data.get("boundary")  # absent when `boundary` itself was invalid
        own = _HYPAR_BOUNDARY_OF[info.field_name]
        if value is not None and boundary is not None and boundary != own:
            raise ValueError(f"belongs to boundary: {own}, not {boundary}; remove it or set "
                             f"boundary: {own}")
        return value

    @model_validator(mode="after")
    def _fields_of_the_boundary(self) -> "HyperbolicParaboloidConfig":
        for name, boundary in _HYPAR_BOUNDARY_OF.items():
            if boundary == self.boundary and getattr(self, name) is None:
                raise ValueError(f"{name} is required with boundary: {self.boundary}")
        return self


# which `boundary` of the hyperbolic paraboloid each of its domain fields belongs to
_HYPAR_BOUNDARY_OF = {"half_width": "rulings", "a_half": "principal", "b_half": "principal"}


class DupinCyclideConfig(_Model):
    """Ring Dupin cyclide with Pratt's (1990) a, b, mu; c^2 = a^2 - b^2; needs c < mu < a."""
    kind: Literal["dupin_cyclide"]
    a: float = Field(gt=0)
    b: float = Field(gt=0)
    mu: float = Field(gt=0)

    @model_validator(mode="after")
    def _ring(self) -> "DupinCyclideConfig":
        if self.b >= self.a:
            raise ValueError(f"b must be < a for a ring cyclide, got a={self.a}, b={self.b}")
        c = math.sqrt(self.a ** 2 - self.b ** 2)
        if not c < self.mu < self.a:
            raise ValueError(f"mu must lie in (c, a) = ({c:.6g}, {self.a:g}) for a ring cyclide, got {self.mu:g}")
        return self


class BSplineConfig(_Model):
    """Tensor-product B-spline from a control-net file (JSON or YAML), scaled by `scale`."""
    kind: Literal["bspline"]
    file: Path
    scale: float = Field(default=1.0, gt=0)

    _file = field_validator("file")(_resolve_file)


class GridConfig(_Model):
    """A point grid Q_k (rows x cols x 3) from a .npy file or a CSV of x,y,z rows with `shape`."""
    kind: Literal["grid"]
    file: Path
    shape: tuple[int, int] | None = None
    scale: float = Field(default=1.0, gt=0)

    _file = field_validator("file")(_resolve_file)


class MeshConfig(_Model):
    """An open, disk-like triangle mesh (any format trimesh reads), resampled to a grid."""
    kind: Literal["mesh"]
    file: Path
    samples: tuple[int, int] = (60, 60)
    scale: float = Field(default=1.0, gt=0)

    _file = field_validator("file")(_resolve_file)


class CadConfig(_Model):
    """A NURBS surface from a CAD file (STEP, IGES or Rhino 3DM), converted to mm by the file's
    units, then scaled by `scale`. `face` (index or name) picks one face of a file with several."""
    kind: Literal["cad"]
    file: Path
    face: int | str | None = None
    scale: float = Field(default=1.0, gt=0)

    _file = field_validator("file")(_resolve_file)

    @field_validator("face")
    @classmethod
    def _face_index(cls, value: int | str | None) -> int | str | None:
        if isinstance(value, int) and value < 0:
            raise ValueError(f"must be a face index >= 0 or a face name, got {value}")
        return value


SurfaceConfig = Annotated[
    Union[EllipsoidConfig, HyperbolicParaboloidConfig, DupinCyclideConfig,
          BSplineConfig, GridConfig, MeshConfig, CadConfig],
    Field(discriminator="kind"),
]


# ---------------------------------------------------------------- stages

class FairingConfig(_Model):
    """Paper eq. 1. `lambda_f: null` skips fairing for smooth kinds; grid and mesh always fit."""
    lambda_f: float | None = Field(default=None, ge=0)
    samples: tuple[int, int] = (60, 60)
    control_points: tuple[int, int] = (24, 24)
    degree: int = Field(default=3, ge=2, le=5)

    @field_validator("samples", "control_points")
    @classmethod
    def _at_least_four(cls, value: tuple[int, int]) -> tuple[int, int]:
        if min(value) < 4:
            raise ValueError(f"must be at least 4 in each direction, got {list(value)}")
        return value


class SeedEdit(_Model):
    """A point in the (u, v) domain and the family it refers to."""
    u: float
    v: float
    family: Literal["max", "min"]


class NetConfig(_Model):
    """Section 3.3: M x N bisection seeding; 3.4: add and delete lines.

    spacing: the coordinates the bisection works in: "parameter" (the paper's unit parameters),
    "arc_length" (equal area per column / row of cells) or "curvature" (equal (|K| + 0.1 mean|K|)
    dA per column / row), see `pipeline.tracing.build_net`.
    """
    rows: int = Field(default=10, ge=1)
    cols: int = Field(default=10, ge=1)
    min_interval: float = Field(default=0.5, gt=0)
    spacing: Literal["parameter", "arc_length", "curvature"] = "parameter"
    tolerance: float = Field(default=1e-9, gt=0)
    add: list[SeedEdit] = []
    delete: list[SeedEdit] = []


class UnfoldConfig(_Model):
    max_iterations: int = Field(default=30, ge=1)
    tolerance: float = Field(default=1e-12, gt=0)


class StripsConfig(_Model):
    """Section 5: two layers glued face to face (5.1) or a plain weave (5.2)."""
    mode: Literal["two_layer", "woven"] = "two_layer"
    visible: Literal["max", "min"] = "max"     # the family on the outside (two_layer)


class NestingConfig(_Model):
    sheet: Literal["auto"] | tuple[float, float] = "auto"
    margin_mm: float = Field(default=5.0, ge=0)
    gap_mm: float = Field(default=2.0, ge=0)
    time_budget_s: float = Field(default=10.0, gt=0)
    seed: int = 0


class OutputConfig(_Model):
    dir: Path | None = None
    plots: bool = True


class JobConfig(_Model):
    surface: SurfaceConfig
    fairing: FairingConfig = FairingConfig()
    net: NetConfig = NetConfig()
    unfold: UnfoldConfig = UnfoldConfig()
    strips: StripsConfig = StripsConfig()
    material: str = "paper"
    nesting: NestingConfig = NestingConfig()
    machine: str = "graphtec_hpgl"
    output: OutputConfig = OutputConfig()

    @field_validator("material")
    @classmethod
    def _known_material(cls, value: str, info: ValidationInfo) -> str:
        from .materials import MaterialError, resolve_material
        try:
            return str(resolve_material(value, (info.context or {}).get("base_dir")))
        except MaterialError as exc:
            raise ValueError(str(exc).removeprefix(f"material {value!r}: ")) from None

    @field_validator("machine")
    @classmethod
    def _known_machine(cls, value: str, info: ValidationInfo) -> str:
        from machines.profiles import ProfileError, resolve_profile_path
        try:
            return str(resolve_profile_path(value, (info.context or {}).get("base_dir")))
        except ProfileError as exc:
            raise ValueError(str(exc).removeprefix("machine: ")) from None

    @property
    def fairing_enabled(self) -> bool:
        return self.fairing.lambda_f is not None or self.surface.kind in ("grid", "mesh")


# ---------------------------------------------------------------- loading

def resolve_config_path(name: str | Path) -> Path:
    """`hood.yaml` -> `configs/hood.yaml`; an existing path is taken as it is."""
    path = Path(name)
    if path.is_file():
        return path
    for candidate in (CONFIGS_DIR / path, CONFIGS_DIR / f"{path}.yaml"):
        if candidate.is_file():
            return candidate
    raise ConfigError(f"{name}: no such config (looked in ., {CONFIGS_DIR.relative_to(PROJECT_ROOT)}/)")


def load_config(name: str | Path) -> tuple[JobConfig, Path]:
    """Read and validate a job config; raise ConfigError with one line per problem."""
    path = resolve_config_path(name)
    shown = _display(path)
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"line {mark.line + 1}, column {mark.column + 1}: " if mark else ""
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise ConfigError(f"{shown}: not valid YAML: {where}{problem}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{shown}: cannot read: {exc}") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{shown}: expected a mapping of sections (surface:, net:, ...), "
                          f"got {type(data).__name__}")
    try:
        cfg = JobConfig.model_validate(data, context={"base_dir": path.parent})
    except ValidationError as exc:
        raise ConfigError([f"{shown}: {line}" for line in describe_validation_error(exc, data)]) from None
    return cfg, path


def _display(path: Path) -> str:
    try:
        return str(path.resolve().relative_to(Path.cwd()))
    except ValueError:
        return str(path)


_KINDS_WITH_TAGS = {"ellipsoid", "hyperbolic_paraboloid", "dupin_cyclide", "bspline", "grid", "mesh", "cad"}


def describe_validation_error(exc: ValidationError, data: Any) -> list[str]:
    """One `field.path: what was expected, got what` line per pydantic error."""
    lines = []
    for err in exc.errors(include_url=False):
        loc = [str(p) for p in err["loc"]]
        # the discriminated union puts the tag into the location: surface.ellipsoid.a -> surface.a
        if len(loc) >= 2 and loc[0] == "surface" and loc[1] in _KINDS_WITH_TAGS:
            del loc[1]
        # union members of Literal | tuple report both branches; keep the path readable
        loc = [p for p in loc if not p.startswith(("literal[", "tuple["))]
        field = ".".join(loc) or "(top level)"
        lines.append(f"{field}: {_expected(err)}")
    return list(dict.fromkeys(lines))


def _expected(err: dict) -> str:
    kind, ctx, got = err["type"], err.get("ctx", {}), err.get("input")
    if kind == "missing":
        return "required field is missing"
    if kind == "extra_forbidden":
        return f"unknown key (got {got!r}); check the spelling against the README's config reference"
    if kind in ("greater_than", "greater_than_equal", "less_than", "less_than_equal"):
        op = {"greater_than": ">", "greater_than_equal": ">=", "less_than": "<",
              "less_than_equal": "<="}[kind]
        bound = next(iter(ctx.values()))
        bound = f"{bound:g}" if isinstance(bound, (int, float)) else bound
        return f"must be {op} {bound}, got {got!r}"
    if kind == "literal_error":
        return f"must be one of {ctx.get('expected')}, got {got!r}"
    if kind in ("union_tag_invalid", "union_tag_not_found"):
        tags = ", ".join(f"'{t}'" for t in sorted(_KINDS_WITH_TAGS))
        return f"kind must be one of {tags}, got {ctx.get('tag', got)!r}" if kind == "union_tag_invalid" \
            else f"needs a 'kind' ({tags})"
    if kind in ("float_parsing", "float_type", "int_parsing", "int_type", "int_from_float"):
        what = "an integer" if kind.startswith("int") else "a number"
        return f"must be {what}, got {got!r}"
    if kind in ("bool_parsing", "bool_type"):
        return f"must be true or false, got {got!r}"
    if kind in ("model_type", "model_attributes_type", "dict_type"):
        return f"must be a mapping of keys, got {got!r}"
    if kind in ("tuple_type", "list_type", "too_short", "too_long"):
        return f"must be a list of the right length, got {got!r}"
    if kind == "value_error":
        return str(ctx.get("error", err["msg"]))
    return f"{err['msg']}, got {got!r}"
