"""Machine profiles: what a cutter or laser can do and how to reach it.

Profiles live in `configs/machines/<name>.yaml` and are named by a job's `machine:` key (a
profile name or a path). Units: mm and mm/s unless a field says otherwise; the bed origin and
axis directions are given in the machine's own frame, with the sheet's (0, 0) at `origin`.
"""
from __future__ import annotations

from pathlib import Path
from typing import Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError

PROFILES_DIR = Path(__file__).resolve().parent.parent / "configs" / "machines"


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class SerialSettings(_Model):
    kind: Literal["serial"] = "serial"
    baudrate: int = Field(default=9600, gt=0)
    bytesize: Literal[7, 8] = 8
    parity: Literal["N", "E", "O"] = "N"
    stopbits: Literal[1, 2] = 1
    flow_control: Literal["none", "xonxoff", "rtscts"] = "none"
    # pacing for devices without flow control: bytes per chunk and pause between chunks
    chunk_bytes: int = Field(default=256, gt=0)
    chunk_pause_s: float = Field(default=0.0, ge=0)
    dtr_on_open: bool = False


class UsbSettings(_Model):
    kind: Literal["usb"] = "usb"
    vendor_id: int = Field(ge=0, le=0xFFFF)
    product_ids: list[int] = Field(min_length=1)
    interface: int = 0
    chunk_bytes: int = Field(default=1024, gt=0, le=1024)
    timeout_s: float = Field(default=5.0, gt=0)


class Bed(_Model):
    width_mm: float = Field(gt=0)
    height_mm: float = Field(gt=0)
    margin_mm: float = Field(default=5.0, ge=0)
    origin: Literal["bottom_left", "top_left", "bottom_right", "top_right"] = "bottom_left"
    x_axis: Literal["right", "left", "down", "up"] = "right"
    y_axis: Literal["up", "down", "right", "left"] = "up"


class Layer(_Model):
    """Settings of one toolpath layer (cut, score, label)."""
    speed_mm_s: float = Field(gt=0)
    force_g: float | None = Field(default=None, gt=0)     # drag knife (HPGL FS / GPGL pressure)
    power_pct: float | None = Field(default=None, ge=0, le=100)  # laser
    passes: int = Field(default=1, ge=1)


class MachineProfile(_Model):
    name: str
    description: str = ""
    dialect: Literal["hpgl", "camm_gl", "gpgl", "gcode"]
    units_per_mm: float = Field(gt=0)   # HPGL 40/mm, or 1021/25.4 for 1021 per inch; GPGL 20; G-code 1
    bed: Bed
    cut: Layer
    score: Layer
    label: Layer
    travel_speed_mm_s: float = Field(default=100.0, gt=0)
    blade_offset_mm: float = Field(default=0.0, ge=0)     # drag knife tip offset
    swivel_angle_deg: float = Field(default=10.0, ge=0, le=180)  # corners sharper than this get a swivel arc
    overcut_mm: float = Field(default=0.0, ge=0)
    kerf_mm: float = Field(default=0.0, ge=0)              # laser beam width
    air_assist: bool = False
    laser_mode_required: bool = False                      # GRBL $32=1
    transport: SerialSettings | UsbSettings = Field(discriminator="kind")


class ProfileError(ValueError):
    """A machine profile that is missing or invalid; the message names the file and the field."""


def resolve_profile_path(name: str | Path, base_dir: Path | None = None) -> Path:
    path = Path(name)
    candidates = [path] if path.suffix else []
    if base_dir is not None and path.suffix:
        candidates.append(base_dir / path)
    candidates += [PROFILES_DIR / path, PROFILES_DIR / f"{path}.yaml"]
    for candidate in candidates:
        if candidate.is_file():
            return candidate
    known = ", ".join(sorted(p.stem for p in PROFILES_DIR.glob("*.yaml")))
    raise ProfileError(f"machine: no profile named {str(name)!r} (known: {known}; or give a path)")


def load_profile(name: str | Path, base_dir: Path | None = None) -> MachineProfile:
    path = resolve_profile_path(name, base_dir)
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
        return MachineProfile.model_validate(data)
    except yaml.YAMLError as exc:
        raise ProfileError(f"{path}: not valid YAML: {str(exc).splitlines()[0]}") from None
    except ValidationError as exc:
        lines = [f"{path}: {'.'.join(map(str, e['loc']))}: {e['msg']}" for e in exc.errors(include_url=False)]
        raise ProfileError("\n".join(lines)) from None
