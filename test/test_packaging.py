"""The build paths a ROS user has: `colcon build`, then `ros2 run reach_ca <node>`.

A copy of the source tree (without .venv, .git and build artefacts) is built with colcon into a
temporary directory, so nothing is written into the checkout. The install tree is then checked
for what the ament index and `ros2 run` look up:

* ``share/ament_index/resource_index/packages/reach_ca``: the marker the index finds;
* ``share/reach_ca/package.xml`` and ``share/reach_ca/config/...``: the share directory;
* ``lib/reach_ca/<node>``: ``ros2 run`` runs only executable files found there.

``ros2`` itself is not among the wheels, so its lookup is done here with ament_index_python,
exactly as ros2run does it (prefix from the index, then ``<prefix>/lib/<package>/<executable>``).
"""
import ast
import configparser
import os
from pathlib import Path
import shutil
import subprocess
import sys

import pytest

from catkin_pkg.package import parse_package

REPO = Path(__file__).resolve().parents[1]
PACKAGE = 'reach_ca'
NODES = ('avoider', 'sim', 'mpc')
COLCON_TIMEOUT_S = 300

# Not copied into the build source: environments, VCS data and anything a build leaves behind.
_TOP_LEVEL_SKIP = {'.venv', 'venv', '.git', 'build', 'install', 'log', 'out', '.tox',
                   '.pytest_cache', '.hypothesis', '.mypy_cache', '.ruff_cache'}


def _ignore(directory, names):
    skip = {n for n in names if n == '__pycache__' or n.endswith('.egg-info')}
    if Path(directory).resolve() == REPO:
        skip |= _TOP_LEVEL_SKIP & set(names)
    return skip


def _setup_py_keyword(name):
    """Return the literal value of keyword `name` in setup.py's setup(...) call."""
    tree = ast.parse((REPO / 'setup.py').read_text(encoding='utf-8'))
    constants = {}
    for node in tree.body:
        if isinstance(node, ast.Assign) and len(node.targets) == 1 \
                and isinstance(node.targets[0], ast.Name):
            try:
                constants[node.targets[0].id] = ast.literal_eval(node.value)
            except ValueError:
                pass
    for node in ast.walk(tree):
        if isinstance(node, ast.Call) and getattr(node.func, 'id', None) == 'setup':
            for kw in node.keywords:
                if kw.arg == name:
                    if isinstance(kw.value, ast.Name):
                        return constants[kw.value.id]
                    return ast.literal_eval(kw.value)
    raise AssertionError(f'setup.py: no literal {name}= in the setup() call')


@pytest.fixture(scope='module')
def colcon_build(tmp_path_factory):
    """Build a copy of the package with colcon; return (install prefix, colcon output)."""
    work = tmp_path_factory.mktemp('colcon')
    src = work / 'src' / PACKAGE
    shutil.copytree(REPO, src, symlinks=True, ignore=_ignore)
    env = dict(os.environ)
    env['COLCON_HOME'] = str(work / 'colcon_home')  # no user defaults (e.g. --symlink-install)
    env.pop('COLCON_DEFAULTS_FILE', None)
    cmd = [
        sys.executable, '-c', 'import sys; from colcon_core.command import main; sys.exit(main())',
        '--log-base', str(work / 'log'),
        'build',
        '--base-paths', str(work / 'src'),
        '--build-base', str(work / 'build'),
        '--install-base', str(work / 'install'),
        # colcon-core's own handlers only (others depend on which extensions are installed):
        # the build's output in full, for the failure message and the checks below.
        '--event-handlers', 'console_direct+',
    ]
    proc = subprocess.run(cmd, cwd=work, env=env, stdout=subprocess.PIPE,
                          stderr=subprocess.STDOUT, text=True, timeout=COLCON_TIMEOUT_S,
                          check=False)
    return proc, work / 'install' / PACKAGE, src


@pytest.fixture(scope='module')
def prefix(colcon_build):
    proc, install_prefix, _ = colcon_build
    if proc.returncode != 0:
        pytest.fail(f'colcon build failed (exit {proc.returncode}):\n{proc.stdout}')
    return install_prefix


def test_colcon_build_succeeds_without_implicit_fallbacks(colcon_build):
    proc, _, _ = colcon_build
    assert proc.returncode == 0, proc.stdout
    assert (colcon_build[1] / 'share' / 'colcon-core' / 'packages' / PACKAGE).is_file(), \
        f'colcon built no package {PACKAGE}:\n{proc.stdout}'
    # colcon-ros installs the marker and package.xml itself when setup.py forgets them, with a
    # warning; this package must install them explicitly.
    assert "doesn't explicitly install" not in proc.stdout, proc.stdout


def test_install_tree_has_index_marker_and_manifest(prefix):
    marker = prefix / 'share' / 'ament_index' / 'resource_index' / 'packages' / PACKAGE
    assert marker.is_file(), f'missing ament index marker {marker}'
    manifest = prefix / 'share' / PACKAGE / 'package.xml'
    assert manifest.is_file()
    assert manifest.read_bytes() == (REPO / 'package.xml').read_bytes()


def test_install_tree_has_config(prefix, colcon_build):
    _, _, src = colcon_build
    share = prefix / 'share' / PACKAGE
    # Every directory of YAML files under config/ (the docs point nodes at config/static/*.yaml,
    # config/vehicles/*.yaml and config/fleets/*.yaml on an install too).
    subs = ['config'] + sorted(str(d.relative_to(src)) for d in (src / 'config').iterdir()
                               if d.is_dir() and list(d.glob('*.yaml')))
    assert {'config/scenarios', 'config/static', 'config/vehicles', 'config/fleets'} <= set(subs)
    for sub in subs:
        wanted = sorted(p.name for p in (src / sub).glob('*.yaml'))
        got = sorted(p.name for p in (share / sub).glob('*.yaml'))
        assert got == wanted, f'{sub}/*.yaml in the source tree vs share/{PACKAGE}/{sub}'
    assert list((share / 'config').rglob('*.yaml')), \
        f'no YAML under share/{PACKAGE}/config (config/*.yaml is missing from the source tree)'
    # the SROS2 policy, where `ros2 security create_permission` finds it on an install
    wanted = sorted(p.name for p in (src / 'config' / 'sros2').glob('*.xml'))
    assert wanted and sorted(p.name for p in (share / 'config' / 'sros2').glob('*.xml')) == wanted


def _installed_entry_points(prefix):
    """console_scripts of the egg-info colcon installed: {name: 'module:function'}."""
    pattern = f'lib/python3*/site-packages/{PACKAGE}-*.egg-info/entry_points.txt'
    files = sorted(prefix.glob(pattern))
    assert files, f'no entry_points.txt in an egg-info under {prefix / "lib"}'
    parser = configparser.ConfigParser()
    parser.optionxform = str
    parser.read(files[0], encoding='utf-8')
    return dict(parser['console_scripts']) if parser.has_section('console_scripts') else {}


@pytest.mark.parametrize('node', NODES)
def test_node_executables_are_installed_where_ros2_run_looks(prefix, node):
    exe = prefix / 'lib' / PACKAGE / node
    assert exe.is_file(), f'missing {exe}; lib/{PACKAGE} has {sorted(os.listdir(exe.parent))}'
    assert os.access(exe, os.X_OK), f'{exe} is not executable'
    assert exe.read_text(encoding='utf-8').startswith('#!'), f'{exe} has no shebang'
    assert _installed_entry_points(prefix).get(node) == f'reach_ca.nodes.{node}:main'


def test_lib_dir_holds_only_executables(prefix):
    lib = prefix / 'lib' / PACKAGE
    entries = sorted(lib.iterdir())
    assert entries, f'{lib} is empty'
    for entry in entries:
        assert entry.is_file() and os.access(entry, os.X_OK), f'{entry} is not an executable'
        assert entry.suffix != '.py', f'{entry}: ros2 run wants console scripts, not .py files'


def test_ament_index_finds_the_package_like_ros2_run(prefix, monkeypatch):
    from ament_index_python.packages import get_package_prefix
    from ament_index_python.packages import get_package_share_directory

    monkeypatch.setenv('AMENT_PREFIX_PATH', str(prefix))
    assert Path(get_package_prefix(PACKAGE)) == prefix
    share = Path(get_package_share_directory(PACKAGE))
    assert share == prefix / 'share' / PACKAGE
    assert (share / 'package.xml').is_file()
    # ros2run.api.get_executable_path: <prefix>/lib/<package>/<name>, executable files only.
    lib = Path(get_package_prefix(PACKAGE)) / 'lib' / PACKAGE
    found = sorted(p.name for p in lib.iterdir() if p.is_file() and os.access(p, os.X_OK))
    assert set(NODES) <= set(found), found


@pytest.mark.parametrize('node', NODES)
def test_entry_point_module_is_in_the_install_tree(prefix, colcon_build, node):
    """Every node module in the source tree is installed (find_packages found its package)."""
    _, _, src = colcon_build
    module = f'reach_ca.nodes.{node}'
    # a shipped node's module missing from the source tree is a failure, not a reason to skip
    assert (src / 'reach_ca' / 'nodes' / f'{node}.py').is_file(), f'{module} is missing from the source tree'
    site = sorted(prefix.glob('lib/python3*/site-packages'))
    assert site, f'no site-packages under {prefix / "lib"}'
    probe = ('import importlib.util\n'
             'try:\n'
             f'    spec = importlib.util.find_spec({module!r})\n'
             'except ImportError:\n'
             '    spec = None\n'
             'print(spec.origin if spec else "")\n')
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(str(p) for p in site))
    # cwd outside the checkout: `python -c` puts the cwd first on sys.path.
    out = subprocess.run([sys.executable, '-c', probe], env=env, cwd=prefix,
                         stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                         timeout=60, check=False)
    assert out.returncode == 0, out.stdout
    origin = out.stdout.strip().splitlines()[-1] if out.stdout.strip() else ''
    assert origin.startswith(str(prefix)), f'{module} resolved to {origin!r}, not the install tree'


def test_package_xml_parses_and_matches_setup_py(prefix):
    manifest = parse_package(str(REPO / 'package.xml'))  # validates against format 3 rules
    assert manifest.package_format == 3
    assert manifest.name == PACKAGE == _setup_py_keyword('name')
    assert manifest.version == _setup_py_keyword('version')
    assert manifest.get_build_type() == 'ament_python'
    assert [lic for lic in manifest.licenses] == ['Apache-2.0']
    # The version colcon actually built.
    pkg_info = sorted(prefix.glob(f'lib/python3*/site-packages/{PACKAGE}-*.egg-info/PKG-INFO'))
    assert pkg_info, 'no egg-info in the install tree'
    versions = [line.split(':', 1)[1].strip()
                for line in pkg_info[0].read_text(encoding='utf-8').splitlines()
                if line.startswith('Version:')]
    assert versions == [manifest.version]


def _imported_top_level_names():
    names = set()
    for path in (REPO / PACKAGE).rglob('*.py'):
        tree = ast.parse(path.read_text(encoding='utf-8'), filename=str(path))
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                names.update(alias.name.split('.')[0] for alias in node.names)
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names.add(node.module.split('.')[0])
    return names


def test_ros_imports_are_declared_in_package_xml():
    """Every ROS package the code imports is an exec_depend, so rosdep installs it."""
    manifest = parse_package(str(REPO / 'package.xml'))
    declared = {dep.name for dep in manifest.exec_depends}
    ros = {n for n in _imported_top_level_names()
           if n == 'rclpy' or n.endswith(('_msgs', '_interfaces')) or n.startswith('ament_')}
    assert ros <= declared, f'imported but not in package.xml: {sorted(ros - declared)}'


def test_python_requirements_are_declared_in_package_xml():
    """install_requires (pip) and package.xml (rosdep) name the same Python dependencies."""
    rosdep_key = {'numpy': 'python3-numpy', 'scipy': 'python3-scipy', 'pyyaml': 'python3-yaml',
                  'matplotlib': 'python3-matplotlib', 'cvxpy': 'python3-cvxpy-pip',
                  # no rosdep key: pip installs clarabel as a dependency of cvxpy
                  'clarabel': None}
    manifest = parse_package(str(REPO / 'package.xml'))
    declared = {dep.name for dep in manifest.exec_depends}
    for requirement in _setup_py_keyword('install_requires'):
        name = requirement.split(';')[0].strip()
        for sep in '<>=!~[ ':
            name = name.split(sep)[0]
        name = name.lower()
        assert name in rosdep_key, \
            f'{requirement}: add its rosdep key to package.xml and to this test'
        if rosdep_key[name]:
            assert rosdep_key[name] in declared, f'{requirement}: {rosdep_key[name]} not declared'
