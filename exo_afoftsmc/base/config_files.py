"""Finding and reading the project's YAML parameter files (the same files the nodes take)."""
from __future__ import annotations

import copy
import functools
import os
import sys
from pathlib import Path
from typing import Any

import yaml

from exo_afoftsmc.base.errors import InputError
from exo_afoftsmc.base.param_spec import flatten

PACKAGE = "exo_afoftsmc"
#: The paper's scenarios (math.md §6), what Table 1 and the robustness study cover.
PAPER_CASES = ("nominal", "mismatch", "mismatch_offset")
#: Every standard case: the paper's and the scripted therapy session (issue 15).
CASES = PAPER_CASES + ("session",)
#: The folder holding the exo_afoftsmc package: the work tree, or site-packages when installed.
_ROOT = Path(__file__).resolve().parents[2]


def _is_source_tree(root: Path) -> bool:
    """True for this project's work tree (a checkout, or what an editable or symlink install
    points into): its ``package.xml`` names the package and ``config/`` is beside it."""
    manifest = root / "package.xml"
    return ((root / "config").is_dir() and manifest.is_file()
            and f"<name>{PACKAGE}</name>" in manifest.read_text(errors="replace"))


def _install_prefixes() -> list[Path]:
    """Prefixes an installed copy may live in, most specific first: the one this module was
    installed into (``<prefix>/lib/pythonX.Y/site-packages/exo_afoftsmc``: pip, pip --user,
    colcon, Debian's ``lib/python3/dist-packages``), the running interpreter's (a venv), then
    every ament prefix on ``AMENT_PREFIX_PATH`` that holds the package."""
    site_dir = _ROOT
    found = [site_dir.parents[2]] if len(site_dir.parents) > 2 else []
    found += [Path(sys.prefix)]
    marker = Path("share", "ament_index", "resource_index", "packages", PACKAGE)
    for entry in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep):
        if entry and (Path(entry) / marker).is_file():
            found.append(Path(entry))
    return list(dict.fromkeys(found))


def config_dir() -> Path:
    """The directory of the parameter files: ``<repo>/config`` when this module runs from the
    work tree (a checkout, ``pip install -e``, ``colcon build --symlink-install``: the files
    being edited), else the installed ``<prefix>/share/exo_afoftsmc/config`` (``pip install .``,
    ``colcon build``), found from where this module is installed without any environment."""
    root = _ROOT
    if _is_source_tree(root):
        return root / "config"
    tried = []
    for prefix in _install_prefixes():
        candidate = prefix / "share" / PACKAGE / "config"
        if (candidate / "cases").is_dir():
            return candidate
        tried.append(str(candidate))
    raise InputError("config", f"cannot find the {PACKAGE} config directory (looked in the work "
                     f"tree {root} and in {', '.join(tried)}); reinstall the package")


def read_yaml(path: str | Path) -> dict[str, Any]:
    """The mapping in a parameter file (a fresh copy: the caller may change it). A file is
    parsed once for as long as it is unchanged (same size and modification time): a study
    resolves the same few files for every one of its runs."""
    path = Path(path)
    try:
        stat = path.stat()
    except OSError:
        stat = None
    if stat is None or not path.is_file():
        raise InputError(str(path), "no such parameter file")
    return copy.deepcopy(_parsed(str(path.resolve()), stat.st_mtime_ns, stat.st_size))


@functools.lru_cache(maxsize=64)
def _parsed(path: str, _mtime_ns: int, _size: int) -> dict[str, Any]:
    try:
        data = yaml.safe_load(Path(path).read_text()) or {}
    except yaml.YAMLError as exc:
        raise InputError(path, f"malformed YAML: {exc}") from exc
    if not isinstance(data, dict):
        raise InputError(path, "a parameter file must be a mapping of node names")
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
