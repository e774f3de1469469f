"""The README says what the code declares."""
import re
from pathlib import Path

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


GRAPH_SCRIPT = r'''
import json, sys, time
import rclpy
from rclpy.node import Node
rclpy.init()
n = Node('readme_graph_probe')
# argv: JSON {node: [[name, type, direction], ...]}, the endpoints the README lists. Discovery
# on a loaded machine brings a node's endpoints in over seconds: the probe waits until every
# listed endpoint is seen (or 45 s), then a second more for any the README does not list.
want = {w: {tuple(e) for e in rows} for w, rows in json.loads(sys.argv[1]).items()}


def graph():
    out = {}
    for w in want:
        out[w] = {
            'out': n.get_publisher_names_and_types_by_node(w, '/'),
            'in': n.get_subscriber_names_and_types_by_node(w, '/'),
            'service': n.get_service_names_and_types_by_node(w, '/'),
        }
    return out


def seen(g, w):
    return {(name, t, d) for d, rows in g[w].items() for name, types in rows for t in types}


deadline = time.monotonic() + 45
out = {}
while time.monotonic() < deadline:
    rclpy.spin_once(n, timeout_sec=0.1)
    names = {name for name, ns in n.get_node_names_and_namespaces()}
    if all(w in names for w in want):
        out = graph()
        if all(want[w] <= seen(out, w) for w in want):
            break
end = time.monotonic() + 1.0
while time.monotonic() < end:
    rclpy.spin_once(n, timeout_sec=0.1)
if all(w in {name for name, ns in n.get_node_names_and_namespaces()} for w in want):
    out = graph()
print(json.dumps(out))
'''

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


def test_topic_tables_match_the_running_nodes(tmp_path):
    import json
    import subprocess
    import sys

    from ros_helpers import Proc, domain_id_lease, ros_env

    with domain_id_lease() as dom:
        env = ros_env(dom)
        with Proc(['dynamics_node', '--ros-args', '-p', 'publish_clock:=true'], env=env), \
                Proc(['heading_controller_node'], env=env):
            expected = {node: sorted(_readme_rows(node))
                        for node in ('dynamics_node', 'heading_controller_node')}
            res = subprocess.run([sys.executable, '-c', GRAPH_SCRIPT, json.dumps(expected)],
                                 env=env, capture_output=True, text=True, timeout=90)
    graph = json.loads(res.stdout.strip().splitlines()[-1])
    for node in ('dynamics_node', 'heading_controller_node'):
        live = set()
        for direction in ('out', 'in', 'service'):
            for name, types in graph[node][direction]:
                if name in _STANDARD or name.startswith(f'/{node}/') and name.endswith(
                        ('_parameters', '_parameter_types', '_parameters_atomically',
                         'describe_parameters', 'get_type_description')):
                    continue
                for t in types:
                    live.add((name, t, direction))
        assert live == _readme_rows(node), (
            f'{node}: README lists {sorted(_readme_rows(node) - live)} that the node lacks; '
            f'the node has {sorted(live - _readme_rows(node))} that the README lacks')


def _bd_sim_examples():
    blocks = re.findall(r'```bash\n(.*?)```', README, re.S)
    cmds = []
    for block in blocks:
        text = block.replace('\\\n', ' ')
        for line in text.splitlines():
            line = line.split('#')[0].strip()
            if line.startswith('bd-sim ') and '--forcing-from' not in line:
                cmds.append(line)
    return cmds


def test_readme_bd_sim_examples_run():
    import shlex
    import subprocess

    cmds = _bd_sim_examples()
    assert len(cmds) >= 3
    root = Path(__file__).resolve().parent.parent
    for cmd in cmds:
        res = subprocess.run(shlex.split(cmd), cwd=root, capture_output=True, text=True,
                             timeout=300)
        assert res.returncode == 0, f'{cmd}\n{res.stderr}'
        assert res.stdout.strip(), cmd
