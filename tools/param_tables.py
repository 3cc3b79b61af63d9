#!/usr/bin/env python3
"""Write each node's parameter table into its doc from the node's ``PARAMETERS`` spec.

``python tools/param_tables.py`` rewrites the generated blocks (softgrip_ros/parameters.py's
markers) in the docs named by ``softgrip_ros.nodes.PARAMETER_DOCS``, appending a "Parameters"
section to a doc that has none yet; ``--check`` writes nothing and exits 1 naming each doc
that differs from its node's spec. ``test/test_parameter_docs.py`` runs the same check.
"""

from __future__ import annotations

import argparse
import importlib
from pathlib import Path
import sys

ROOT = Path(__file__).resolve().parent.parent


def expected(node: str) -> str:
    """Return the generated block for one node, from its module's PARAMETERS."""
    from softgrip_ros import parameters
    module = importlib.import_module(f'softgrip_ros.nodes.{node}')
    return parameters.table_block(node, module.PARAMETERS)


def updated(text: str, node: str, block: str) -> str:
    """Return a doc's text with the node's block replaced, or appended in a new section."""
    from softgrip_ros import parameters
    old = parameters.documented_block(text, node)
    if old is not None:
        return text.replace(old, block)
    return text.rstrip('\n') + f'\n\n## Parameters\n\n{block}\n'


def main(argv: list[str] | None = None) -> int:
    """Write (or with --check, compare) every node's table; return the exit status."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--check', action='store_true', help='compare only; exit 1 on a drift')
    args = parser.parse_args(argv)
    sys.path.insert(0, str(ROOT))
    from softgrip_ros.nodes import PARAMETER_DOCS
    drifted = []
    for node, doc in PARAMETER_DOCS.items():
        path = ROOT / doc
        text = path.read_text(encoding='utf-8')
        new = updated(text, node, expected(node))
        if new != text:
            drifted.append(f'{doc}: the {node} table differs from its PARAMETERS')
            if not args.check:
                path.write_text(new, encoding='utf-8')
    for line in drifted:
        print(line if args.check else f'wrote {line.split(":")[0]}')
    return 1 if drifted and args.check else 0


if __name__ == '__main__':
    raise SystemExit(main())
