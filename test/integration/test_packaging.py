"""Packaging checks: the tree is one ament_python package that colcon and pip both install.

* colcon (a real ROS 2 workspace) builds it into the standard ament layout;
* `pip install .` and `pip install -e .` (the project venv) make the venv an ament prefix;
* package.xml, setup.py and setup.cfg agree and declare every distribution the code imports;
* every console script names a module of the tree that defines `main`;
* every file the tools read (config/, config/cases/, the packages' data/) is installed, and the
  tools run from a non-editable pip install and from colcon builds (copy and symlink), started
  from a directory outside the source tree, with no AMENT_PREFIX_PATH or PYTHONPATH of ours.

The colcon and pip builds run on the real tree (pip on a copy of it, so that its in-tree build
directories stay out of the work tree) into temporary directories that are removed afterwards.
"""
import ast
import configparser
import contextlib
import csv
import importlib.util
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
PACKAGE = 'exo_afoftsmc'
LAUNCHER = REPO / 'scripts' / 'exo_launcher.py'
SITE = Path('lib', f'python{sys.version_info.major}.{sys.version_info.minor}', 'site-packages')

# What the package promises (design notes): one executable per node and tool, as
# `name = module:function` (the console_scripts notation).
EXPECTED_SCRIPTS = dict(
    (name.strip(), target.strip()) for name, target in (line.split('=') for line in """
exo_reference = exo_reference.node:main
exo_plant_sim = exo_plant_sim.node:main
exo_controller = exo_afoftsmc.controller.node:main
exo_record = exo_afoftsmc.bags.record:main
exo_replay = exo_afoftsmc.bags.replay:main
exo_analyze = exo_afoftsmc.analysis.analyze:main
exo_experiment = exo_afoftsmc.studies.experiment:main
exo_offline = exo_afoftsmc.studies.offline:main
exo_foxglove = exo_afoftsmc.views.foxglove_bridge:main
""".strip().splitlines()))
EXEC_DEPENDS = {
    'rclpy', 'sensor_msgs', 'std_msgs', 'trajectory_msgs', 'rosgraph_msgs', 'diagnostic_msgs',
    'std_srvs', 'builtin_interfaces', 'rcl_interfaces',
    'python3-numpy', 'python3-yaml', 'python3-matplotlib',
    'python3-rosbags-pip', 'mcap-ros2-support',
}
TEST_DEPENDS = {'python3-pytest', 'python3-pytest-timeout', 'python3-hypothesis',
                'python3-colcon-common-extensions'}
INSTALL_REQUIRES = {
    'numpy', 'pyyaml', 'mcap', 'rosbags', 'zstandard', 'matplotlib', 'foxglove-sdk', 'numba',
    'ros-jazzy-rclpy', 'ros-jazzy-common-interfaces',
}
TEST_EXTRA = {'pytest', 'hypothesis', 'pytest-timeout', 'pytest-rerunfailures',
              'colcon-common-extensions', 'mcap-bag-parser', 'websockets', 'distributed'}
# Each top-level module the packages import from outside the tree and the standard library,
# with its rosdep key in package.xml (rosdistro rosdep/python.yaml; ROS packages by name).
# None: rosdep has no key for that Python module; it comes with the keyed one named after it.
# A new import fails test_every_import_is_declared until it is declared here and in setup.py.
IMPORT_KEYS = {
    'numpy': 'python3-numpy', 'yaml': 'python3-yaml', 'matplotlib': 'python3-matplotlib',
    'rosbags': 'python3-rosbags-pip', 'mcap': 'mcap-ros2-support',
    'zstandard': None,      # with mcap (mcap-ros2-support)
    'rclpy': 'rclpy', 'builtin_interfaces': 'builtin_interfaces',
    'rcl_interfaces': 'rcl_interfaces', 'rosgraph_msgs': 'rosgraph_msgs', 'std_msgs': 'std_msgs',
    'std_srvs': 'std_srvs', 'sensor_msgs': 'sensor_msgs', 'trajectory_msgs': 'trajectory_msgs',
    'diagnostic_msgs': 'diagnostic_msgs',
    'opensim': None,        # the `opensim` extra of setup.py (a PyPI wheel, no rosdep key)
    'foxglove': None,       # foxglove-sdk (PyPI, no rosdep key): install_requires
    'distributed': None,    # dask.distributed: the `cluster` extra (exo_experiment --scheduler)
    'numba': None,          # PyPI (package.xml says so): install_requires
}
OPTIONAL_EXTRAS = {'opensim': 'opensim', 'distributed': 'cluster'}
SOURCE_PACKAGES = ('exo_afoftsmc', 'exo_plant_sim', 'exo_reference')
DATA_PACKAGES = ('exo_reference', 'exo_plant_sim')
# Top-level entries of the work tree that are not sources (outputs, caches, the venv).
NOT_SOURCES = {'.git', '.venv', 'build', 'install', 'log', 'bags', 'out', '.pytest_cache'}


def _run(cmd, *, timeout, **kwargs):
    """Run cmd; fail the test with its output unless it exits 0."""
    cmd = [str(c) for c in cmd]
    result = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, **kwargs)
    assert result.returncode == 0, (
        f'{" ".join(cmd)} exited {result.returncode}\n'
        f'--- stdout\n{result.stdout[-6000:]}\n--- stderr\n{result.stderr[-6000:]}')
    return result


def _tool(name):
    """Path of a command installed next to this interpreter (the venv), else on PATH."""
    beside = Path(sys.executable).with_name(name)
    path = str(beside) if beside.exists() else shutil.which(name)
    assert path, f'{name} is not installed (it comes with `pip install -e .[test]`)'
    return path


def _requirement_name(line):
    return re.match(r'[A-Za-z0-9._-]+', line).group(0).lower().replace('_', '-')


# --- what setup.py declares, read back through setuptools itself --------------------------------

@pytest.fixture(scope='module')
def metadata():
    """Name, version, console scripts and requirements as `setup.py egg_info` writes them."""
    with tempfile.TemporaryDirectory(prefix='exo_egg_info_') as tmp:
        _run([sys.executable, 'setup.py', '-q', 'egg_info', '--egg-base', tmp],
             cwd=REPO, timeout=120)
        (egg_info,) = Path(tmp).glob('*.egg-info')
        pkg_info = (egg_info / 'PKG-INFO').read_text()
        entry_points = configparser.ConfigParser()
        entry_points.optionxform = str
        entry_points.read(egg_info / 'entry_points.txt')
        requires = {'': []}
        section = ''
        for line in (egg_info / 'requires.txt').read_text().splitlines():
            line = line.strip()
            if line.startswith('['):
                section = line.strip('[]')
                requires[section] = []
            elif line:
                requires[section].append(line)
    return {
        'name': re.search(r'^Name: (.+)$', pkg_info, re.M).group(1).strip(),
        'version': re.search(r'^Version: (.+)$', pkg_info, re.M).group(1).strip(),
        'console_scripts': dict(entry_points['console_scripts']),
        'requires': requires,
    }


def test_console_scripts_are_the_promised_ones(metadata):
    assert metadata['console_scripts'] == EXPECTED_SCRIPTS


def test_install_requires_and_test_extra(metadata):
    base = metadata['requires']['']
    assert {_requirement_name(r) for r in base} >= INSTALL_REQUIRES
    rclpy = next(r for r in base if _requirement_name(r) == 'ros-jazzy-rclpy')
    assert '[fastrtps]' in rclpy.replace(' ', ''), rclpy
    assert {_requirement_name(r) for r in metadata['requires'].get('test', [])} >= TEST_EXTRA


def test_setup_cfg_sends_scripts_to_lib_package():
    cfg = configparser.ConfigParser()
    cfg.read(REPO / 'setup.cfg')
    assert cfg.get('develop', 'script_dir') == f'$base/lib/{PACKAGE}'
    assert cfg.get('install', 'install_scripts') == f'$base/lib/{PACKAGE}'


def test_scripts_dir_has_one_launcher_per_console_script(metadata):
    """scripts/<exe> (shipped to lib/<pkg>/ by pip) exists for every console script, as the
    launcher itself; nothing else is in scripts/."""
    assert LAUNCHER.read_text().startswith('#!/usr/bin/env python3\n')
    assert os.access(LAUNCHER, os.X_OK)
    wrappers = {p.name for p in (REPO / 'scripts').iterdir()} - {LAUNCHER.name}
    assert wrappers == set(metadata['console_scripts'])
    for name in wrappers:
        path = REPO / 'scripts' / name
        assert path.resolve() == LAUNCHER.resolve(), f'{path} is not a link to {LAUNCHER.name}'
        assert os.access(path, os.X_OK), path


# --- the launcher runs the console script of the name it is started as ------------------------

def _fake_install(root, dist, scripts):
    """A site dir holding distribution `dist` whose console scripts call exo_probe_mod.main."""
    site = root / 'site'
    info = site / f'{dist}-9.9.9.dist-info'
    info.mkdir(parents=True)
    (info / 'METADATA').write_text(f'Metadata-Version: 2.1\nName: {dist}\nVersion: 9.9.9\n')
    lines = ''.join(f'{name} = exo_probe_mod:main\n' for name in scripts)
    (info / 'entry_points.txt').write_text('[console_scripts]\n' + lines)
    (site / 'exo_probe_mod.py').write_text(
        'import sys\n\n\ndef main():\n'
        '    print("probe", sys.argv[1:])\n'
        '    return 7\n')
    return site


def _run_launcher_as(name, site, tmp_path):
    exe = tmp_path / 'lib' / name
    exe.parent.mkdir(exist_ok=True)
    shutil.copy2(LAUNCHER, exe)
    env = dict(os.environ, PYTHONPATH=str(site),
               PATH=os.pathsep.join([str(Path(sys.executable).parent), os.environ['PATH']]))
    # Started through its shebang, as `ros2 run` does.
    return subprocess.run([str(exe), 'a', '--b'], capture_output=True, text=True, env=env,
                          timeout=60)


def test_launcher_runs_the_main_of_its_own_name(tmp_path):
    site = _fake_install(tmp_path, PACKAGE, ['exo_probe'])
    result = _run_launcher_as('exo_probe', site, tmp_path)
    assert result.returncode == 7, result.stderr
    assert result.stdout == "probe ['a', '--b']\n"


def test_launcher_rejects_a_name_without_entry_point(tmp_path):
    site = _fake_install(tmp_path, PACKAGE, ['exo_probe'])
    result = _run_launcher_as('exo_unknown', site, tmp_path)
    assert result.returncode == 2
    assert 'exo_unknown' in result.stderr and result.stdout == ''


def test_launcher_ignores_other_distributions_scripts(tmp_path):
    site = _fake_install(tmp_path, 'someone_else', ['exo_probe'])
    result = _run_launcher_as('exo_probe', site, tmp_path)
    assert result.returncode == 2, result.stdout
    assert 'probe' not in result.stdout


# --- package.xml ---------------------------------------------------------------------------------

def test_package_xml(metadata):
    root = ET.parse(REPO / 'package.xml').getroot()
    assert root.tag == 'package' and root.get('format') == '3'
    # setuptools may write the distribution name with '-' for '_' (same name once normalized)
    assert root.findtext('name') == PACKAGE == metadata['name'].replace('-', '_')
    assert root.findtext('version') == '0.1.0' == metadata['version']
    assert root.findtext('license') == 'Apache-2.0'
    assert root.findtext('description').strip()
    maintainer = root.find('maintainer')
    assert maintainer.text.strip() == 'exo_afoftsmc team'
    assert re.fullmatch(r'[^@\s]+@[^@\s]+\.[a-z]+', maintainer.get('email'))
    assert root.findtext('export/build_type') == 'ament_python'
    exec_depends = [e.text for e in root.findall('exec_depend')]
    depends = [e.text for e in root.findall('depend')]
    test_depends = [e.text for e in root.findall('test_depend')]
    assert set(exec_depends + depends) >= EXEC_DEPENDS
    assert set(test_depends + depends) >= TEST_DEPENDS
    everything = exec_depends + depends + test_depends
    assert len(everything) == len(set(everything)), 'a dependency is listed twice'


def _imported_modules():
    """Top-level names of the absolute imports in the packages' sources, outside the standard
    library and the tree itself (function-level and optional imports included)."""
    found = set()
    for package in SOURCE_PACKAGES:
        for path in sorted((REPO / package).rglob('*.py')):
            for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
                if isinstance(node, ast.Import):
                    found.update(alias.name.split('.')[0] for alias in node.names)
                elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                    found.add(node.module.split('.')[0])
    return found - set(sys.stdlib_module_names) - set(SOURCE_PACKAGES) - {'__future__'}


def _requirement_closure(requirements):
    """Normalized names of the installed distributions `pip install` of `requirements` brings."""
    from importlib.metadata import PackageNotFoundError, requires
    from packaging.requirements import Requirement
    seen, todo = set(), [Requirement(r) for r in requirements]
    while todo:
        req = todo.pop()
        name = _requirement_name(req.name)
        if name in seen:
            continue
        seen.add(name)
        try:
            deps = requires(req.name) or []
        except PackageNotFoundError:
            continue
        for dep in map(Requirement, deps):
            if dep.marker is None or any(dep.marker.evaluate({'extra': extra})
                                         for extra in req.extras | {''}):
                todo.append(dep)
    return seen


def test_every_import_is_declared(metadata):
    """Each distribution the code imports is declared: in setup.py (install_requires, directly,
    or through the ROS wheels for ROS packages; the opensim extra for opensim) and, where
    rosdep has a key, in package.xml."""
    from importlib.metadata import packages_distributions
    imported = _imported_modules()
    assert imported == set(IMPORT_KEYS), (
        f'imports not in IMPORT_KEYS: {sorted(imported - set(IMPORT_KEYS))}; '
        f'no longer imported: {sorted(set(IMPORT_KEYS) - imported)}')
    root = ET.parse(REPO / 'package.xml').getroot()
    xml_keys = {e.text for tag in ('depend', 'exec_depend') for e in root.findall(tag)}
    missing_keys = {m: k for m, k in IMPORT_KEYS.items() if k is not None and k not in xml_keys}
    assert not missing_keys, f'package.xml lacks the rosdep keys {missing_keys}'
    base = metadata['requires']['']
    direct = {_requirement_name(r) for r in base}
    closure = _requirement_closure(base)
    owners = packages_distributions()
    for module in sorted(imported):
        dists = {_requirement_name(d) for d in owners.get(module, [])}
        assert dists, f'{module} is imported but not installed in the test venv'
        if module in OPTIONAL_EXTRAS:
            extra = {_requirement_name(r) for r in metadata['requires'].get(OPTIONAL_EXTRAS[module], [])}
            assert dists & extra, f'{module} ({dists}) is not in the {OPTIONAL_EXTRAS[module]} extra'
        elif any(d.startswith('ros-') for d in dists):
            assert dists & closure, f'{module} ({dists}) does not come with {sorted(direct)}'
        else:
            assert dists & direct, f'{module} ({dists}) is imported but not in install_requires'


# --- every console script names a module of the tree that defines main ------------------------

def _defines(tree, name):
    for node in tree.body:
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) and node.name == name:
            return True
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            if any((alias.asname or alias.name) == name for alias in node.names):
                return True
        if isinstance(node, ast.Assign):
            if any(isinstance(t, ast.Name) and t.id == name for t in node.targets):
                return True
    return False


@pytest.mark.parametrize('script', sorted(EXPECTED_SCRIPTS))
def test_console_script_module_exists_and_defines_main(script, monkeypatch):
    module, func = EXPECTED_SCRIPTS[script].split(':')
    monkeypatch.syspath_prepend(str(REPO))
    try:
        spec = importlib.util.find_spec(module)
    except ModuleNotFoundError as exc:
        pytest.fail(f'{script}: {exc}')
    assert spec is not None and spec.origin, f'{script}: module {module} does not exist'
    origin = Path(spec.origin).resolve()
    assert REPO in origin.parents, f'{script}: {module} found at {origin}, outside the tree'
    tree = ast.parse(origin.read_text(), filename=str(origin))
    assert _defines(tree, func), f'{script}: {origin} defines no top-level {func}'


# --- the installed layout ------------------------------------------------------------------------

def _files_under(directory):
    return sorted(str(p.relative_to(directory)) for p in Path(directory).rglob('*')
                  if p.is_file() and '__pycache__' not in p.parts)


def _assert_same_files(installed, source):
    """installed/ holds exactly the files of source/ (sub-directories included), same bytes."""
    wanted = _files_under(source)
    assert wanted, f'{source} is empty'
    assert _files_under(installed) == wanted, f'{installed} differs from {source}'
    for name in wanted:
        assert (Path(installed) / name).read_bytes() == (Path(source) / name).read_bytes(), name


def _assert_ament_prefix(prefix, scripts):
    """prefix holds the ament index marker, package.xml, all of config/ (config/cases/ too)
    and lib/<pkg>/<exe>."""
    marker = prefix / 'share' / 'ament_index' / 'resource_index' / 'packages' / PACKAGE
    assert marker.is_file(), f'no ament index marker {marker}'
    share = prefix / 'share' / PACKAGE
    assert (share / 'package.xml').read_bytes() == (REPO / 'package.xml').read_bytes()
    assert (REPO / 'config' / 'cases').is_dir()
    _assert_same_files(share / 'config', REPO / 'config')
    for name in scripts:
        exe = prefix / 'lib' / PACKAGE / name
        assert exe.is_file(), f'missing executable {exe}'
        assert os.access(exe, os.X_OK), f'{exe} is not executable'
        assert exe.read_text().startswith('#!'), f'{exe} has no shebang'


def _assert_package_data(site):
    """Every file of the packages' data/ folders is installed as package data."""
    for package in DATA_PACKAGES:
        _assert_same_files(site / package / 'data', REPO / package / 'data')


def _ament_prefix_of_package(prefix):
    """What ament_index_python reports for the package with AMENT_PREFIX_PATH=prefix."""
    code = ('from ament_index_python.packages import get_package_prefix\n'
            f'print(get_package_prefix({PACKAGE!r}))')
    env = dict(os.environ, AMENT_PREFIX_PATH=str(prefix))
    return Path(_run([sys.executable, '-c', code], env=env, timeout=60).stdout.strip())


def _sources_only(directory, names):
    return [n for n in names if n in NOT_SOURCES or n == '__pycache__' or n.endswith('.egg-info')] \
        if Path(directory) == REPO else [n for n in names if n == '__pycache__']


def _build_outputs_in_tree():
    """Top-level entries of the work tree that a build writing into it would create."""
    return {p.name for p in REPO.iterdir()
            if p.name in {'build', 'install', 'log'} or p.name.endswith('.egg-info')}


@contextlib.contextmanager
def _colcon_build(mode):
    """`colcon build` of the work tree into a temp dir: copying (the default) or with
    `--symlink-install` (the installed modules and files link back into the tree)."""
    colcon = _tool('colcon')
    before = _build_outputs_in_tree()
    with tempfile.TemporaryDirectory(prefix='exo_colcon_') as tmp:
        tmp = Path(tmp)
        env = dict(os.environ, COLCON_HOME=str(tmp / 'colcon_home'))  # no user defaults
        listed = _run([colcon, '--log-base', tmp / 'log', 'list', '--names-only',
                       '--base-paths', REPO], cwd=tmp, env=env, timeout=120)
        symlink = ['--symlink-install'] if mode == 'symlink' else []
        _run([colcon, '--log-base', tmp / 'log', 'build', '--base-paths', REPO, *symlink,
              '--build-base', tmp / 'build', '--install-base', tmp / 'install'],
             cwd=tmp, env=env, timeout=300)
        created = _build_outputs_in_tree() - before
        yield {'prefix': tmp / 'install' / PACKAGE, 'install': tmp / 'install',
               'listed': listed.stdout.split(), 'created_in_tree': created,
               'symlink': bool(symlink)}


@contextlib.contextmanager
def _pip_install(mode):
    """A fresh venv with the package pip-installed from a copy of the tree.

    regular: `pip install .` with its dependencies from the package index, as a user does,
    then the copy is deleted (nothing can fall back to it); editable: `pip install -e .
    --no-deps` (the layout only: the project venv itself is such an install)."""
    with tempfile.TemporaryDirectory(prefix='exo_pip_') as tmp:
        tmp = Path(tmp)
        source = tmp / 'source'
        shutil.copytree(REPO, source, symlinks=True, ignore=_sources_only)
        venv = tmp / 'venv'
        _run([sys.executable, '-m', 'venv', '--without-pip', venv], timeout=120)
        editable = mode == 'editable'
        how = ['--no-deps', '-e'] if editable else []
        _run([sys.executable, '-m', 'pip', '--python', venv / 'bin' / 'python', 'install',
              '--disable-pip-version-check', '--no-input', '--progress-bar', 'off', *how, source],
             timeout=600)
        if not editable:
            shutil.rmtree(source)
        yield {'venv': venv, 'editable': editable}


@pytest.fixture(scope='module')
def builds():
    """The installs, each made once per module when a test first asks for it."""
    made = {}
    with contextlib.ExitStack() as stack:
        def get(kind, mode):
            if (kind, mode) not in made:
                maker = _colcon_build if kind == 'colcon' else _pip_install
                made[kind, mode] = stack.enter_context(maker(mode))
            return made[kind, mode]
        yield get


@pytest.fixture(scope='module', params=['copy', 'symlink'])
def colcon_install(request, builds):
    return builds('colcon', request.param)


@pytest.fixture(scope='module', params=['regular', 'editable'])
def pip_venv(request, builds):
    return builds('pip', request.param)


def test_colcon_finds_only_this_package(colcon_install):
    """Nothing under .venv/, build/, bags/ ... is taken for a package of the workspace."""
    assert colcon_install['listed'] == [PACKAGE]


def test_colcon_build_leaves_the_source_tree_alone(colcon_install):
    assert not colcon_install['created_in_tree']


def test_colcon_install_layout(colcon_install, metadata):
    prefix = colcon_install['prefix']
    _assert_ament_prefix(prefix, metadata['console_scripts'])
    if not colcon_install['symlink']:         # symlink: the packages stay in the tree
        _assert_package_data(prefix / SITE)
    assert _ament_prefix_of_package(prefix) == prefix


def test_pip_install_makes_the_venv_an_ament_prefix(pip_venv, metadata):
    venv = pip_venv['venv']
    _assert_ament_prefix(venv, metadata['console_scripts'])
    assert _ament_prefix_of_package(venv) == venv
    for name in metadata['console_scripts']:
        assert (venv / 'lib' / PACKAGE / name).read_bytes() == LAUNCHER.read_bytes()
        assert os.access(venv / 'bin' / name, os.X_OK), f'pip installed no bin/{name}'
    if not pip_venv['editable']:
        _assert_package_data(venv / SITE)


def test_pip_install_metadata_serves_the_launchers(pip_venv, metadata):
    """The installed entry-point metadata, which the lib/<pkg> launchers read, is complete."""
    code = ('import json\nfrom importlib.metadata import entry_points\n'
            'print(json.dumps({ep.name: ep.value for ep in entry_points(group="console_scripts")'
            f' if ep.dist.name.replace("-", "_") == {PACKAGE!r}}}))')
    # cwd outside the work tree: `-c` puts cwd on sys.path, and an in-tree *.egg-info from
    # the project's own editable install would otherwise answer instead of the venv's metadata.
    result = _run([pip_venv['venv'] / 'bin' / 'python', '-c', code], cwd=pip_venv['venv'],
                  timeout=60)
    assert json.loads(result.stdout) == metadata['console_scripts']


# --- the tools run from each install, as a user starts them ---------------------------------------

# What the test run adds to the environment and a user's shell does not have: the Makefile's
# AMENT_PREFIX_PATH, PYTHONPATH, and what the ROS wheels' bootstrapper of the project venv set
# (LD_LIBRARY_PATH into .venv, and the flag that would stop another venv's bootstrapper).
NOT_A_USERS_ENV = ('AMENT_PREFIX_PATH', 'PYTHONPATH', 'COLCON_PREFIX_PATH', 'LD_LIBRARY_PATH',
                   '_ROS_WHEELS_BOOTSTRAP_COMPLETE')
PROBE = ('import json, exo_afoftsmc, exo_plant_sim, exo_reference\n'
         'from exo_afoftsmc.base.config_files import config_dir\n'
         'from exo_reference.gait import BUILTIN_CSV\n'
         'print(json.dumps([m.__file__ for m in (exo_afoftsmc, exo_plant_sim, exo_reference)]'
         ' + [str(config_dir()), str(BUILTIN_CSV)]))')
LAWS = ('afoftsmc', 'csmc', 'ftsmc')
STANDARD_CASES = ('nominal', 'mismatch', 'mismatch_offset')


class Installed:
    """How a user starts the tools of one install, from a directory outside the tree.

    pip: the venv's bin/<exe>, nothing sourced. colcon: `source install/local_setup.bash`,
    then lib/<pkg>/<exe> (what `ros2 run` starts), with the ROS Python (here the project
    venv's, which has rclpy) first on PATH."""

    def __init__(self, kind, build, cwd):
        self.kind, self.cwd = kind, cwd
        self.env = {k: v for k, v in os.environ.items() if k not in NOT_A_USERS_ENV}
        if kind == 'pip':
            self.prefix = build['venv']
            self.python = self.prefix / 'bin' / 'python'
            self.outside_tree = True
        else:
            self.prefix = build['prefix']
            self.python = 'python'
            self.setup = build['install'] / 'local_setup.bash'
            self.env['PATH'] = os.pathsep.join([str(Path(sys.executable).parent), self.env['PATH']])
            self.outside_tree = not build['symlink']

    def argv(self, exe, *args):
        if self.kind == 'pip':
            return [self.prefix / 'bin' / exe if exe != 'python' else self.python, *args]
        target = self.python if exe == 'python' else self.prefix / 'lib' / PACKAGE / exe
        return ['bash', '-c', 'source "$0" && exec "$@"', self.setup, target, *args]

    def run(self, exe, *args, timeout=300):
        return _run(self.argv(exe, *args), env=self.env, cwd=self.cwd, timeout=timeout)


@pytest.fixture(params=['pip', 'colcon-copy', 'colcon-symlink'])
def installed(request, builds, tmp_path):
    kind, _, mode = request.param.partition('-')
    build = builds('pip', 'regular') if kind == 'pip' else builds('colcon', mode)
    cwd = tmp_path / 'user'
    cwd.mkdir()
    return Installed(kind, build, cwd)


def _in(path, directory):
    return Path(directory).resolve() in Path(path).resolve().parents


def test_installed_modules_and_files_are_the_installs_own(installed):
    """The modules, the config directory and the builtin gait come from the install prefix
    (from the tree for a symlink install), found with no environment of ours."""
    *modules, config, gait = json.loads(installed.run('python', '-c', PROBE).stdout)
    if installed.outside_tree:
        for module in modules:
            assert _in(module, installed.prefix) and not _in(module, REPO), module
        assert Path(config) == installed.prefix / 'share' / PACKAGE / 'config'
        assert _in(gait, installed.prefix) and Path(gait).is_file()
    else:
        assert all(_in(module, REPO) for module in modules), modules
        assert Path(config).resolve() == REPO / 'config'


def _table(text):
    """exo_offline's tables without the wall-time column and line (the run's own timing)."""
    rows = []
    for line in text.splitlines():
        if line.startswith('|'):
            rows.append(line.rstrip('| ').rsplit('|', 1)[0])
        elif line.strip() and not line.startswith('wall time'):
            rows.append(line)
    return rows


@pytest.mark.timeout(900)
def test_exo_offline_runs_the_standard_cases_from_the_install(installed):
    """`exo_offline --case all` from the install gives the tree's numbers for every case."""
    args = ('--case', 'all', '--duration', '0.2')
    got = installed.run('exo_offline', *args).stdout
    tree = _run([_tool('exo_offline'), *args], cwd=installed.cwd, timeout=300).stdout
    for case in STANDARD_CASES:
        assert f'## Case {case}:' in got, got
    assert all(f'| {law} ' in got for law in LAWS), got
    assert _table(got) == _table(tree)


@pytest.mark.timeout(900)
def test_exo_experiment_runs_from_the_install(installed, ros_domain):
    """A short ROS run of every node of the install (recorder, reference, controller, plant as
    processes over DDS) on a case file, recorded and analysed."""
    out = installed.cwd / 'run'
    installed.run('exo_experiment', '--controller', 'csmc', '--case', 'mismatch',
                  '--duration', '0.3', '--no-figures', '--domain-id', str(ros_domain),
                  '--output', out, timeout=600)
    bag = out / 'csmc_mismatch'
    assert (bag / 'metadata.yaml').is_file() and list(bag.glob('*.mcap'))
    assert (out / 'report.md').is_file()
    with open(out / 'metrics.csv', newline='') as f:
        rows = list(csv.DictReader(f))
    assert [(r['controller'], r['case'], r['steps']) for r in rows] == [('csmc', 'mismatch', '300')] * 2
