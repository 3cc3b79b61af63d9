"""What setup.py declares, read without running it (setup.py calls setup() on import)."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def console_scripts() -> dict[str, str]:
    """Return setup.py's console_scripts as {executable: 'module:function'}."""
    tree = ast.parse((ROOT / 'setup.py').read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Dict):
            for key, value in zip(node.keys, node.values):
                if isinstance(key, ast.Constant) and key.value == 'console_scripts':
                    entries = [ast.literal_eval(e) for e in value.elts]
                    return dict(
                        (name.strip(), target.strip())
                        for name, target in (e.split('=') for e in entries))
    raise AssertionError('setup.py has no console_scripts')
