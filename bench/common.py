"""What every benchmark here shares: the command line, the JSON file, the yes/no verdict."""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def parser(description: str) -> argparse.ArgumentParser:
    """Return an argument parser with the --json option every benchmark takes."""
    result = argparse.ArgumentParser(description=description)
    result.add_argument('--json', type=Path, help='also write the results here')
    return result


def write_json(path: Path | None, results: dict) -> None:
    """Write the results as JSON when a path was given."""
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(results, indent=2))


def verdict(met: bool) -> str:
    """Return the printed verdict of a target."""
    return 'yes' if met else 'NO'
