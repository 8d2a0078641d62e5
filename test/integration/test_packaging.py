"""Packaging checks: the tree is one ament_python package that colcon and pip both install.

* colcon (a real ROS 2 workspace) builds it into the standard ament layout;
* `pip install .` and `pip install -e .` (the project venv) make the venv an ament prefix;
* package.xml, setup.py and setup.cfg agree and declare what the code needs;
* every console script names a module of the tree that defines `main`.

The colcon and pip builds run on the real tree (pip on a copy of it, so that its in-tree build
directories stay out of the work tree) into temporary directories that are removed afterwards.
"""
import ast
import configparser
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
exo_controller = exo_afoftsmc.controller_node:main
exo_record = exo_afoftsmc.record:main
exo_replay = exo_afoftsmc.replay:main
exo_analyze = exo_afoftsmc.analyze:main
exo_experiment = exo_afoftsmc.experiment:main
exo_offline = exo_afoftsmc.offline:main
""".strip().splitlines()))
EXEC_DEPENDS = {
    'rclpy', 'sensor_msgs', 'std_msgs', 'trajectory_msgs', 'rosgraph_msgs', 'diagnostic_msgs',
    'std_srvs', 'builtin_interfaces', 'rcl_interfaces',
    'python3-numpy', 'python3-yaml', 'python3-matplotlib',
}
TEST_DEPENDS = {'python3-pytest', 'python3-hypothesis'}
INSTALL_REQUIRES = {
    'numpy', 'pyyaml', 'mcap', 'rosbags', 'matplotlib',
    'ros-jazzy-rclpy', 'ros-jazzy-common-interfaces',
}
TEST_EXTRA = {'pytest', 'hypothesis', 'colcon-common-extensions'}
REFERENCE_DATA_PATTERNS = ('*.csv', '*.mot', '*.md')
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

def _assert_ament_prefix(prefix, scripts):
    """prefix holds the ament index marker, package.xml, the config and lib/<pkg>/<exe>."""
    marker = prefix / 'share' / 'ament_index' / 'resource_index' / 'packages' / PACKAGE
    assert marker.is_file(), f'no ament index marker {marker}'
    share = prefix / 'share' / PACKAGE
    assert (share / 'package.xml').read_bytes() == (REPO / 'package.xml').read_bytes()
    configs = sorted((REPO / 'config').glob('*.yaml'))
    assert configs, 'config/ has no *.yaml to install'
    assert sorted(p.name for p in (share / 'config').glob('*.yaml')) == [p.name for p in configs]
    for config in configs:
        assert (share / 'config' / config.name).read_bytes() == config.read_bytes()
    for name in scripts:
        exe = prefix / 'lib' / PACKAGE / name
        assert exe.is_file(), f'missing executable {exe}'
        assert os.access(exe, os.X_OK), f'{exe} is not executable'
        assert exe.read_text().startswith('#!'), f'{exe} has no shebang'


def _assert_reference_data(site):
    """The data files of exo_reference are installed as package data."""
    source = REPO / 'exo_reference' / 'data'
    wanted = sorted({p.name for pattern in REFERENCE_DATA_PATTERNS for p in source.glob(pattern)})
    installed = site / 'exo_reference' / 'data'
    assert sorted(p.name for p in installed.glob('*')) == wanted
    for name in wanted:
        assert (installed / name).read_bytes() == (source / name).read_bytes()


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


@pytest.fixture(scope='module')
def colcon_install():
    """`colcon build` of the work tree (copying install, no symlinks) into a temp dir."""
    colcon = _tool('colcon')
    before = _build_outputs_in_tree()
    with tempfile.TemporaryDirectory(prefix='exo_colcon_') as tmp:
        tmp = Path(tmp)
        env = dict(os.environ, COLCON_HOME=str(tmp / 'colcon_home'))  # no user defaults
        listed = _run([colcon, '--log-base', tmp / 'log', 'list', '--names-only',
                       '--base-paths', REPO], cwd=tmp, env=env, timeout=120)
        _run([colcon, '--log-base', tmp / 'log', 'build', '--base-paths', REPO,
              '--build-base', tmp / 'build', '--install-base', tmp / 'install'],
             cwd=tmp, env=env, timeout=300)
        created = _build_outputs_in_tree() - before
        yield {'prefix': tmp / 'install' / PACKAGE, 'listed': listed.stdout.split(),
               'created_in_tree': created}


def test_colcon_finds_only_this_package(colcon_install):
    """Nothing under .venv/, build/, bags/ ... is taken for a package of the workspace."""
    assert colcon_install['listed'] == [PACKAGE]


def test_colcon_build_leaves_the_source_tree_alone(colcon_install):
    assert not colcon_install['created_in_tree']


def test_colcon_install_layout(colcon_install, metadata):
    prefix = colcon_install['prefix']
    _assert_ament_prefix(prefix, metadata['console_scripts'])
    _assert_reference_data(prefix / SITE)
    assert _ament_prefix_of_package(prefix) == prefix


@pytest.fixture(scope='module', params=['regular', 'editable'])
def pip_venv(request):
    """A fresh venv with the package pip-installed (`pip install [-e] .`, no dependencies)."""
    with tempfile.TemporaryDirectory(prefix='exo_pip_') as tmp:
        tmp = Path(tmp)
        source = tmp / 'source'
        shutil.copytree(REPO, source, symlinks=True, ignore=_sources_only)
        venv = tmp / 'venv'
        _run([sys.executable, '-m', 'venv', '--without-pip', venv], timeout=120)
        editable = ['-e'] if request.param == 'editable' else []
        _run([sys.executable, '-m', 'pip', '--python', venv / 'bin' / 'python', 'install',
              '--no-deps', '--disable-pip-version-check', '--no-input', *editable, source],
             timeout=300)
        yield {'venv': venv, 'editable': bool(editable)}


def test_pip_install_makes_the_venv_an_ament_prefix(pip_venv, metadata):
    venv = pip_venv['venv']
    _assert_ament_prefix(venv, metadata['console_scripts'])
    assert _ament_prefix_of_package(venv) == venv
    for name in metadata['console_scripts']:
        assert (venv / 'lib' / PACKAGE / name).read_bytes() == LAUNCHER.read_bytes()
        assert os.access(venv / 'bin' / name, os.X_OK), f'pip installed no bin/{name}'
    if not pip_venv['editable']:
        _assert_reference_data(venv / SITE)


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
