"""YAML configuration files: loading with errors that name the file and the key."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import yaml


class ConfigError(ValueError):
    """A configuration file is missing, malformed or holds a bad value; says where."""


class Section:
    """A mapping read from a config file that knows where it came from (for error messages)."""

    def __init__(self, data: Any, where: str):
        if not isinstance(data, dict):
            raise ConfigError(f"{where}: expected a mapping, got {type(data).__name__}")
        self.data = data
        self.where = where

    def _path(self, key: str) -> str:
        return f"{self.where}.{key}" if ":" in self.where else f"{self.where}: {key}"

    def has(self, key: str) -> bool:
        return key in self.data

    def section(self, key: str, default: dict | None = None) -> "Section":
        if key not in self.data:
            if default is None:
                raise ConfigError(f"{self._path(key)}: missing")
            return Section(default, self._path(key))
        return Section(self.data[key], self._path(key))

    def sections(self, key: str) -> list["Section"]:
        items = self.data.get(key)
        if not isinstance(items, list):
            raise ConfigError(f"{self._path(key)}: expected a list")
        return [Section(item, f"{self._path(key)}[{i}]") for i, item in enumerate(items)]

    def number(self, key: str, default: float | None = None, *, minimum: float | None = None,
               maximum: float | None = None) -> float:
        if key not in self.data:
            if default is None:
                raise ConfigError(f"{self._path(key)}: missing")
            return float(default)
        value = self.data[key]
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value):
            raise ConfigError(f"{self._path(key)}: expected a finite number, got {value!r}")
        if minimum is not None and value < minimum:
            raise ConfigError(f"{self._path(key)}: {value!r} is below the minimum {minimum:g}")
        if maximum is not None and value > maximum:
            raise ConfigError(f"{self._path(key)}: {value!r} is above the maximum {maximum:g}")
        return float(value)

    def integer(self, key: str, default: int | None = None, *, minimum: int | None = None) -> int:
        value = self.number(key, default, minimum=minimum)
        if value != int(value):
            raise ConfigError(f"{self._path(key)}: expected an integer, got {self.data[key]!r}")
        return int(value)

    def flag(self, key: str, default: bool) -> bool:
        value = self.data.get(key, default)
        if not isinstance(value, bool):
            raise ConfigError(f"{self._path(key)}: expected true or false, got {value!r}")
        return value

    def text(self, key: str, default: str | None = None, *, choices=None) -> str:
        if key not in self.data:
            if default is None:
                raise ConfigError(f"{self._path(key)}: missing")
            return default
        value = self.data[key]
        if not isinstance(value, str):
            raise ConfigError(f"{self._path(key)}: expected text, got {value!r}")
        if choices is not None and value not in choices:
            raise ConfigError(f"{self._path(key)}: {value!r} is not one of {', '.join(choices)}")
        return value

    def array(self, key: str, shape: tuple[int, ...] | None = None, default=None) -> np.ndarray:
        if key not in self.data:
            if default is None:
                raise ConfigError(f"{self._path(key)}: missing")
            return np.asarray(default, dtype=float)
        try:
            value = np.asarray(self.data[key], dtype=float)
        except (TypeError, ValueError):
            raise ConfigError(f"{self._path(key)}: expected numbers, got {self.data[key]!r}") from None
        if shape is not None and value.shape != shape:
            raise ConfigError(f"{self._path(key)}: expected shape {shape}, got {value.shape}")
        if not np.all(np.isfinite(value)):
            raise ConfigError(f"{self._path(key)}: values must be finite")
        return value


def load_yaml(path, expected_format: str | None = None) -> Section:
    """Return the top-level mapping of a YAML file; check its `format` field if asked."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read ({exc.strerror or exc})") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: not valid YAML ({exc})") from None
    section = Section(data if data is not None else {}, str(path))
    if expected_format is not None:
        found = section.text("format")
        if found != expected_format:
            raise ConfigError(f"{path}: format is {found!r}, expected {expected_format!r}")
    return section


def resolve(base_file, reference: str) -> Path:
    """Return a file referenced from a config file, relative to that file's folder."""
    ref = Path(reference)
    return ref if ref.is_absolute() else Path(base_file).parent / ref


def read_transform(section: Section) -> np.ndarray:
    """Return a (4, 4) transform from `position` (m) and `quaternion_xyzw` or `rotation` (3x3)."""
    from ..kinematics.se3 import make_transform, pose_from_xyz_quat

    position = section.array("position", (3,))
    if section.has("rotation"):
        rot = section.array("rotation", (3, 3))
        if not np.allclose(rot @ rot.T, np.eye(3), atol=1e-6) or np.linalg.det(rot) < 0:
            raise ConfigError(f"{section.where}: rotation is not a proper rotation matrix")
        return make_transform(rot, position)
    quat = section.array("quaternion_xyzw", (4,))
    norm = np.linalg.norm(quat)
    if abs(norm - 1.0) > 1e-3:
        raise ConfigError(f"{section.where}: quaternion_xyzw has norm {norm:.6g}, expected 1")
    return pose_from_xyz_quat(position, quat / norm)


def transform_to_dict(transform: np.ndarray, digits: int = 9) -> dict:
    """Return {position, quaternion_xyzw} of a (4, 4) transform, rounded for files."""
    from ..kinematics.se3 import quat_from_rotation

    return {"position": [round(float(v), digits) for v in transform[:3, 3]],
            "quaternion_xyzw": [round(float(v), digits)
                                for v in quat_from_rotation(transform[:3, :3])]}


class _Dumper(yaml.SafeDumper):
    """Block style for mappings, flow style ([a, b, c]) for lists of plain values."""


def _represent_list(dumper, data):
    flat = all(isinstance(v, (int, float, str, bool)) or v is None for v in data)
    return dumper.represent_sequence("tag:yaml.org,2002:seq", data, flow_style=flat)


_Dumper.add_representer(list, _represent_list)


def dump_yaml(document) -> str:
    """Return YAML text with keys in insertion order and short lists on one line."""
    return yaml.dump(document, Dumper=_Dumper, sort_keys=False, width=100,
                     default_flow_style=False)


CONFIG_DIR = Path(__file__).resolve().parents[2] / "config"


def config_path(name: str) -> Path:
    """Return a file shipped in the repository's config/ folder (rig, target, cells, loops)."""
    return CONFIG_DIR / name


def sample_bag() -> Path:
    """Return the shipped sample recording, bags/sample_run.mcap (see bags/README.md)."""
    return CONFIG_DIR.parent / "bags" / "sample_run.mcap"
