"""Finding and reading the project's YAML parameter files (the same files the nodes take)."""
from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml

from exo_afoftsmc.errors import InputError
from exo_afoftsmc.param_spec import flatten

PACKAGE = "exo_afoftsmc"
CASES = ("nominal", "mismatch", "mismatch_offset")


def config_dir() -> Path:
    """The installed ``share/exo_afoftsmc/config`` or, in a source tree, ``<repo>/config``."""
    source = Path(__file__).resolve().parent.parent / "config"
    if source.is_dir():
        return source
    try:
        from ament_index_python.packages import get_package_share_directory
        return Path(get_package_share_directory(PACKAGE)) / "config"
    except Exception as exc:  # noqa: BLE001 - any lookup failure means "not installed"
        raise InputError("config", f"cannot find the {PACKAGE} config directory ({exc})") from exc


def read_yaml(path: str | Path) -> dict[str, Any]:
    path = Path(path)
    if not path.is_file():
        raise InputError(str(path), "no such parameter file")
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as exc:
        raise InputError(str(path), f"malformed YAML: {exc}") from exc
    if not isinstance(data, dict):
        raise InputError(str(path), "a parameter file must be a mapping of node names")
    return data


def node_parameters(path: str | Path, node: str) -> dict[str, Any]:
    """The flat ``ros__parameters`` of ``node`` (and of the ``/**`` wildcard) in a params file."""
    data = read_yaml(path)
    out: dict[str, Any] = {}
    for key in ("/**", node, "/" + node):
        section = data.get(key)
        if section is None:
            continue
        if not isinstance(section, dict) or "ros__parameters" not in section:
            raise InputError(str(path), f"section '{key}' has no 'ros__parameters'")
        out.update(flatten(section["ros__parameters"] or {}))
    return out


def resolve_file(name_or_path: str, subdir: str = "") -> Path:
    """A path as given, or ``<config_dir>/<subdir>/<name>.yaml`` for a bare name."""
    p = Path(name_or_path)
    if p.suffix in (".yaml", ".yml") or p.exists():
        return p
    return config_dir() / subdir / f"{name_or_path}.yaml"


def case_file(name_or_path: str) -> Path:
    path = resolve_file(name_or_path, "cases")
    if not path.is_file():
        raise InputError("case", f"unknown case '{name_or_path}' (standard: {', '.join(CASES)}; "
                         "or give a path to a YAML file)")
    return path
