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
