"""launch/bodyfit.launch.py names only what exists; read, not run (no launch_ros here).

Its ``Node(...)`` actions must start executables setup.py declares, of this package; the
parameter names it sets must be parameters those nodes declare; the params file it
defaults to must be a file of ``config/`` that setup.py installs; and setup.py must
install the launch file itself.
"""

import ast
from pathlib import Path

from bodyfit_ros.nodes import pipeline

REPO = Path(__file__).resolve().parents[1]
LAUNCH = REPO / 'launch' / 'bodyfit.launch.py'


def setup_call() -> ast.Call:
    tree = ast.parse((REPO / 'setup.py').read_text())
    return next(node for node in ast.walk(tree) if isinstance(node, ast.Call)
                and getattr(node.func, 'id', None) == 'setup')


def setup_package_name() -> str:
    """setup.py's ``name=`` (a literal or a module-level variable)."""
    tree = ast.parse((REPO / 'setup.py').read_text())
    name = keyword(setup_call(), 'name')
    if isinstance(name, ast.Name):
        name = next(n.value for n in tree.body if isinstance(n, ast.Assign)
                    and any(getattr(t, 'id', None) == name.id for t in n.targets))
    return ast.literal_eval(name)


def keyword(call: ast.Call, name: str):
    return next((k.value for k in call.keywords if k.arg == name), None)


def console_scripts() -> set[str]:
    entry_points = ast.literal_eval(keyword(setup_call(), 'entry_points'))
    return {line.split('=')[0].strip() for line in entry_points['console_scripts']}


def declared_parameters(executable: str) -> set[str]:
    """What the executable's nodes declare (the pipeline: its three nodes')."""
    modules = pipeline.NODES if executable == 'pipeline' else [
        m for m in pipeline.NODES if m.NODE_NAME == executable]
    assert modules, executable
    return {p.name for m in modules for p in m.PARAMS}


def node_actions(tree: ast.Module) -> list[ast.Call]:
    return [node for node in ast.walk(tree) if isinstance(node, ast.Call)
            and getattr(node.func, 'id', None) == 'Node']


def test_launch_file_starts_declared_executables_with_declared_parameters():
    tree = ast.parse(LAUNCH.read_text(), filename=str(LAUNCH))
    assigned = {t.id: n.value for n in ast.walk(tree) if isinstance(n, ast.Assign)
                for t in n.targets if isinstance(t, ast.Name)}
    assert ast.literal_eval(assigned['PACKAGE']) == setup_package_name()
    scripts = console_scripts()
    actions = node_actions(tree)
    started = []
    for action in actions:
        assert ast.unparse(keyword(action, 'package')) == 'PACKAGE'
        executable = ast.literal_eval(keyword(action, 'executable'))
        assert executable in scripts, executable
        started.append(executable)
        name = keyword(action, 'name')
        if name is not None:      # renaming a node would lose its params-file section
            assert ast.literal_eval(name) == executable
        for item in keyword(action, 'parameters').elts:
            value = assigned.get(item.id) if isinstance(item, ast.Name) else item
            if isinstance(value, ast.Dict):
                names = {ast.literal_eval(k) for k in value.keys}
                assert names <= declared_parameters(executable), (executable, names)
    assert sorted(started) == ['pipeline', 'silhouette_node', 'stereo_node', 'tracker_node']


def test_launch_files_default_params_file_exists_and_is_installed():
    tree = ast.parse(LAUNCH.read_text())
    joins = [n for n in ast.walk(tree) if isinstance(n, ast.Call)
             and ast.unparse(n.func) == 'os.path.join']
    parts = [ast.literal_eval(a) for a in joins[0].args[1:]]
    assert (REPO.joinpath(*parts)).is_file(), parts
    data_files = ast.unparse(keyword(setup_call(), 'data_files'))
    assert "'/config', glob('config/*')" in data_files
    assert "'/launch', glob('launch/*.launch.py')" in data_files
    assert LAUNCH.match('launch/*.launch.py')


def test_launch_file_declares_the_arguments_it_uses():
    tree = ast.parse(LAUNCH.read_text())
    calls = [n for n in ast.walk(tree) if isinstance(n, ast.Call)]
    declared = {ast.literal_eval(c.args[0]) for c in calls
                if getattr(c.func, 'id', None) == 'DeclareLaunchArgument'}
    used = {ast.literal_eval(c.args[0]) for c in calls
            if getattr(c.func, 'id', None) == 'LaunchConfiguration'}
    assert used == declared == {'namespace', 'params_file', 'clicks_file', 'use_pipeline'}
