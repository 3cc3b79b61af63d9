"""Each node's parameter table in its doc is the one its PARAMETERS spec generates.

The docs cannot drift from the code: a parameter declared but missing from its doc's table,
documented but gone from the code, or with another default, range, type or description fails
here. `python tools/param_tables.py` rewrites the tables from the code.
"""

from __future__ import annotations

import importlib
from pathlib import Path

import pytest

from softgrip_ros import parameters
from softgrip_ros.nodes import PARAMETER_DOCS

ROOT = Path(__file__).resolve().parent.parent


@pytest.mark.parametrize('node', sorted(PARAMETER_DOCS))
def test_the_docs_table_is_the_one_the_spec_generates(node):
    spec = importlib.import_module(f'softgrip_ros.nodes.{node}').PARAMETERS
    text = (ROOT / PARAMETER_DOCS[node]).read_text(encoding='utf-8')
    block = parameters.documented_block(text, node)
    assert block is not None, f'{PARAMETER_DOCS[node]} has no generated table for {node}'
    documented = parameters.documented_names(block)
    declared = [p.name for p in spec]
    assert [n for n in declared if n not in documented] == [], 'declared, not documented'
    assert [n for n in documented if n not in declared] == [], 'documented, not declared'
    assert block == parameters.table_block(node, spec), (
        f'the table in {PARAMETER_DOCS[node]} differs from the code: run '
        'tools/param_tables.py')


def test_a_parameter_missing_from_a_table_is_found():
    # The check above, against a doc with one row taken out: it must see the gap.
    spec = (parameters.Param('kp', 0.5, 'gain', 0.0, 10.0),
            parameters.Param('axis', 'x', 'axis', choices=('x', 'y')))
    full = parameters.table_block('n', spec)
    cut = '\n'.join(line for line in full.splitlines() if '`axis`' not in line)
    assert parameters.documented_names(parameters.documented_block(cut, 'n')) == ['kp']
    assert parameters.documented_names(parameters.documented_block(full, 'n')) == ['kp', 'axis']
