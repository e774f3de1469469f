"""The README says what the code declares."""
import re
from pathlib import Path

import pytest

from bd_ros.config import NODE_SCHEMAS, markdown_table

README = (Path(__file__).resolve().parent.parent / 'README.md').read_text()


def test_parameter_tables_match_the_declarations():
    for node, schema in NODE_SCHEMAS.items():
        m = re.search(rf'<!-- params:{node} -->\n(.*?)\n<!-- /params:{node} -->', README, re.S)
        assert m, f'README has no parameter table for {node}'
        assert m.group(1).strip() == markdown_table(schema).strip(), (
            f'README table for {node} is out of date: run python -m bd_ros.config')


def test_quick_start_is_two_commands_and_ci_runs_the_second():
    m = re.search(r'#+\s*Quick start.*?```[a-z]*\n(.*?)```', README, re.S | re.I)
    lines = [x.strip() for x in m.group(1).splitlines() if x.strip()]
    assert len(lines) == 2
    ci = (Path(__file__).resolve().parent.parent / '.ci' / 'run').read_text()
    assert lines[1] in ci


#: Endpoints every rclpy node has; the README documents the package's own.
_STANDARD = {'/rosout', '/parameter_events'}


def _readme_rows(node):
    m = re.search(rf'<!-- topics:{node} -->\n(.*?)\n<!-- /topics:{node} -->', README, re.S)
    assert m, f'README has no topic table for {node}'
    rows = set()
    for line in m.group(1).splitlines()[2:]:
        cells = [c.strip().strip('`') for c in line.strip('|').split('|')]
        name = cells[0]
        if name.startswith('~/'):
            name = f'/{node}/{name[2:]}'
        elif not name.startswith('/'):
            name = '/' + name
        rows.add((name, cells[1], cells[2]))
    return rows


def _live_rows(client, node):
    """The node's own endpoints in the graph ``client`` sees: (name, type, direction)."""
    graph = client.node
    live = set()
    for direction, endpoints in (
            ('out', graph.get_publisher_names_and_types_by_node(node, '/')),
            ('in', graph.get_subscriber_names_and_types_by_node(node, '/')),
            ('service', graph.get_service_names_and_types_by_node(node, '/'))):
        for name, types in endpoints:
            if name in _STANDARD or name.startswith(f'/{node}/') and name.endswith(
                    ('_parameters', '_parameter_types', '_parameters_atomically',
                     'describe_parameters', 'get_type_description')):
                continue
            live.update((name, t, direction) for t in types)
    return live


def test_topic_tables_match_the_running_nodes():
    """The graph the running nodes show, as soon as discovery has brought all of it (on a
    loaded machine a node's endpoints arrive over seconds, one by one: the test waits for
    the README's set, then compares, so a missing or extra endpoint still fails)."""
    from ros_helpers import Proc, RosClient, domain_id_lease, ros_env, wait_for

    nodes = ('dynamics_node', 'heading_controller_node')
    want = {node: _readme_rows(node) for node in nodes}
    with domain_id_lease() as dom:
        env = ros_env(dom)
        with Proc(['dynamics_node', '--ros-args', '-p', 'publish_clock:=true'], env=env), \
                Proc(['heading_controller_node'], env=env), \
                RosClient(dom, 'readme_graph_probe') as client:
            def names():
                return {name for name, _ in client.node.get_node_names_and_namespaces()}
            wait_for(lambda: set(nodes) <= names(), 30.0, what='both nodes in the graph')
            try:
                wait_for(lambda: all(_live_rows(client, n) == want[n] for n in nodes), 20.0,
                         interval=0.1, what='the README endpoints')
            except AssertionError:
                pass            # compared below, with the difference in the message
            live = {node: _live_rows(client, node) for node in nodes}
    for node in nodes:
        assert live[node] == want[node], (
            f'{node}: README lists {sorted(want[node] - live[node])} that the node lacks; '
            f'the node has {sorted(live[node] - want[node])} that the README lacks')


#: README examples that run for minutes on purpose (the ten-robot cell to its goals): the same
#: command is in the README with a ``--duration`` cap, which the test runs.
_MINUTES = ('bd-sim --config config/cell_ten.yaml --goals config/cell_ten_goals.yaml',)


def _bd_sim_examples():
    blocks = re.findall(r'```bash\n(.*?)```', README, re.S)
    cmds = []
    for block in blocks:
        text = block.replace('\\\n', ' ')
        for line in text.splitlines():
            line = line.split('#')[0].strip()
            if (line.startswith('bd-sim ') and '--forcing-from' not in line
                    and line not in _MINUTES):
                cmds.append(line)
    return cmds


def test_readme_has_bd_sim_examples():
    assert len(_bd_sim_examples()) >= 3


#: Examples that take long (simulated time resolved every tick in Python, or the planner):
#: their own xdist group, so the other worker runs them beside the rest of this file.
_LONG = ('--goals', '--model full', '--dimensionless', '--runs')


@pytest.mark.parametrize('cmd', [
    pytest.param(c, marks=pytest.mark.xdist_group('test_readme_b')) if any(k in c for k in _LONG)
    else c for c in _bd_sim_examples()])
def test_readme_bd_sim_example_runs(cmd, monkeypatch):
    """A ``bd-sim`` line of the README, as written, exits 0 with output: run through the
    console script's ``main`` in this process, from the repository (the commands' relative
    paths), without an interpreter start-up and its imports."""
    import shlex

    from ros_helpers import bd_sim_in_process

    args = shlex.split(cmd)
    assert args[0] == 'bd-sim'
    monkeypatch.chdir(Path(__file__).resolve().parent.parent)
    res = bd_sim_in_process(*args[1:])
    assert res.returncode == 0, f'{cmd}\n{res.stderr}'
    assert res.stdout.strip(), cmd
