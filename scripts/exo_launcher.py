#!/usr/bin/env python3
"""Launcher for the executables in lib/exo_afoftsmc (what `ros2 run exo_afoftsmc <exe>` runs).

Every other file in scripts/ is a symlink to this one; installers copy it under each name. It
runs the console script of the name it was started as, as declared in setup.py's entry points
(read back from the installed package metadata), so the list of executables lives in setup.py only.
"""
import os
import sys
from importlib.metadata import entry_points

DIST_NAME = 'exo_afoftsmc'


def _ours(entry_point) -> bool:
    dist = getattr(entry_point, 'dist', None)
    return dist is None or dist.name.replace('-', '_').lower() == DIST_NAME


def run(name: str):
    """Load and call the main of console script `name` of this package; return its result."""
    found = [ep for ep in entry_points(group='console_scripts', name=name) if _ours(ep)]
    if not found:
        sys.stderr.write(
            f'{name}: no console script of that name in the installed {DIST_NAME} metadata '
            f'(is {DIST_NAME} installed and on the Python path of {sys.executable}?)\n')
        return 2
    return found[0].load()()


if __name__ == '__main__':
    sys.exit(run(os.path.basename(sys.argv[0])))
