"""Strip materials: thickness, yield strain, layer colours and grain (paper sections 5.1, 5.2).

Units: thickness in mm, yield strain dimensionless (0.01 = 1 %), rotations in degrees.

A material is a YAML file in `configs/materials/` (or any path):

    name: paper                 # must match the file name for files in configs/materials/
    description: 160 g/m2 card
    thickness_mm: 0.2           # t >= 0; t = 0 reproduces the thin strips exactly
    yield_strain: 0.01          # eps > 0, the strain at yield (woven elongation, paper 5.2)
    colours: {max: "#f2c200", min: "#3d7cc9"}   # the max and the min layer (#rrggbb)
    grain: any                  # or a list of allowed rotations on the sheet, e.g. [0, 180]
    sources: ["where the values come from", ...]   # at least one

`load_material(name_or_path)` reads and validates one; every problem is a `MaterialError`
(a `ConfigError`) with one line per problem, and an unknown name lists the known ones.
"""
from __future__ import annotations

import re
from pathlib import Path
from typing import Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from .config import CONFIGS_DIR, describe_validation_error
from .errors import ConfigError

MATERIALS_DIR = CONFIGS_DIR / "materials"
_HEX = re.compile(r"^#[0-9a-fA-F]{6}$")


class MaterialError(ConfigError):
    """A material that cannot be found or read, or whose values are invalid."""


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Colours(_Model):
    """Sheet colours of the two layers, '#rrggbb' (paper 5.1: yellow max, blue min strips)."""
    max: str
    min: str

    @field_validator("max", "min")
    @classmethod
    def _hex(cls, value: str) -> str:
        if not _HEX.match(value):
            raise ValueError(f"must be a colour '#rrggbb', got {value!r}")
        return value.lower()


class Material(_Model):
    """One strip material (see the module docstring)."""
    name: str = Field(min_length=1)
    description: str = ""
    thickness_mm: float = Field(ge=0, le=5)
    yield_strain: float = Field(gt=0, lt=0.5)
    colours: Colours
    grain: Literal["any"] | list[float] = "any"
    sources: list[str] = Field(min_length=1)

    @field_validator("grain")
    @classmethod
    def _rotations(cls, value):
        if value == "any":
            return value
        if not value:
            raise ValueError("must be 'any' or a non-empty list of rotations in degrees")
        if any(not -360 <= r <= 360 for r in value):
            raise ValueError(f"rotations must lie in [-360, 360] degrees, got {value}")
        return [float(r) for r in value]

    @property
    def allowed_rotations_deg(self) -> tuple[float, ...] | None:
        """Rotations a part may be turned by on the sheet (nesting), None for any."""
        return None if self.grain == "any" else tuple(self.grain)

    def colour(self, family: str) -> str:
        """'#rrggbb' of the max or the min layer."""
        if family not in ("max", "min"):
            raise ValueError(f"family must be one of ('max', 'min'), got {family!r}")
        return getattr(self.colours, family)


def material_names() -> list[str]:
    """Names of the materials in configs/materials/."""
    return sorted(p.stem for p in MATERIALS_DIR.glob("*.yaml"))


def resolve_material(name_or_path: str | Path, base_dir: str | Path | None = None) -> Path:
    """A material file: an existing path (absolute, or relative to `base_dir` or the working
    folder), else `configs/materials/<name>.yaml`. MaterialError lists the known names."""
    value = Path(name_or_path)
    candidates = [value] if value.is_absolute() else [
        *([Path(base_dir) / value] if base_dir else []), Path.cwd() / value]
    if value.suffix.lower() in (".yaml", ".yml"):
        candidates.append(MATERIALS_DIR / value.name)
    for c in candidates:
        if c.is_file() and (c.suffix.lower() in (".yaml", ".yml")):
            return c.resolve()
    named = MATERIALS_DIR / f"{value.name}.yaml"
    if named.is_file() and value.suffix == "":
        return named
    known = ", ".join(material_names()) or "(none)"
    raise MaterialError(f"material {str(name_or_path)!r}: no such material; known materials: {known} "
                        f"(files in {MATERIALS_DIR}), or give the path of a YAML file")


def load_material(name_or_path: str | Path | Material, base_dir: str | Path | None = None) -> Material:
    """Read and validate a material by name (configs/materials/<name>.yaml) or path."""
    if isinstance(name_or_path, Material):
        return name_or_path
    path = resolve_material(name_or_path, base_dir)
    shown = str(path)
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except yaml.YAMLError as exc:
        raise MaterialError(f"{shown}: not valid YAML: {str(exc).splitlines()[0]}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise MaterialError(f"{shown}: cannot read: {exc}") from None
    if not isinstance(data, dict):
        raise MaterialError(f"{shown}: expected a mapping (name:, thickness_mm:, ...), got {type(data).__name__}")
    try:
        material = Material.model_validate(data)
    except ValidationError as exc:
        raise MaterialError([f"{shown}: {line}" for line in describe_validation_error(exc, data)]) from None
    if path.parent == MATERIALS_DIR.resolve() and material.name != path.stem:
        raise MaterialError(f"{shown}: name {material.name!r} must match the file name {path.stem!r}")
    return material
