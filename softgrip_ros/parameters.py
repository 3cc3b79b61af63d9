"""One typed description of each node's parameters, for its declaration, its core and its docs.

A node lists its parameters once, as a tuple of :class:`Param` (``PARAMETERS`` in its module,
often joined from the core settings it configures, such as ``control.force_pd.PD_PARAMETERS``).
From that one list:

* the node declares them (``nodes/_parameters.Declarer.declare_all``), with their types, ranges,
  choices, read-only flags and descriptions, so ``ros2 param describe`` shows what the code
  checks;
* a core settings dataclass checks its values against the same ranges (:func:`check_values`),
  so a range or a default is written in one place;
* the docs' tables are generated from it (:func:`markdown_table`, ``tools/param_tables.py``)
  and a test holds each doc's table to its node's list.

Pure Python: no rclpy here.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass
import math
import re
from typing import Any

from softgrip_ros.errors import ConfigError

#: What a default's Python type declares; bool comes before int (bool is an int in Python).
KINDS = ('boolean', 'integer', 'number', 'string', 'strings', 'integers', 'numbers')


@dataclass(frozen=True)
class Param:
    """One parameter: its name, default, description and the values it accepts.

    ``low`` and ``high`` bound a number or an integer (both inclusive); ``choices`` lists a
    string's accepted values; ``read_only`` ones are fixed once the node is built, the others
    may be set while it runs. A name with ``<...>`` in it (``fingertips.<name>.diameter``)
    stands for several, which the node names from its configuration.
    """

    name: str
    default: Any
    description: str
    low: float | None = None
    high: float | None = None
    choices: tuple[str, ...] | None = None
    read_only: bool = False

    def __post_init__(self) -> None:
        kind = self.kind  # raises for a default of no parameter type
        if kind in ('number', 'integer') and (self.low is None or self.high is None):
            raise ConfigError(f'parameter {self.name}: a {kind} needs low and high')
        if self.choices is not None and kind != 'string':
            raise ConfigError(f'parameter {self.name}: choices are for strings')
        if not self.is_template:
            reason = self.refuses(self.default)
            if reason:
                raise ConfigError(f'parameter {self.name}: its default {reason}')

    @property
    def kind(self) -> str:
        """Return the parameter's type, one of :data:`KINDS`, from its default."""
        value = self.default
        if isinstance(value, bool):
            return 'boolean'
        if isinstance(value, int):
            return 'integer'
        if isinstance(value, float):
            return 'number'
        if isinstance(value, str):
            return 'string'
        if isinstance(value, (list, tuple)):
            if all(isinstance(v, str) for v in value):
                return 'strings'
            if all(isinstance(v, int) and not isinstance(v, bool) for v in value):
                return 'integers'
            if all(isinstance(v, float) for v in value):
                return 'numbers'
        raise ConfigError(f'parameter {self.name}: no parameter type holds {value!r}')

    @property
    def is_template(self) -> bool:
        """Return whether the name stands for several (it has a ``<...>`` part)."""
        return '<' in self.name

    def matches(self, name: str) -> bool:
        """Return whether a declared name is this parameter (or one its template stands for)."""
        if not self.is_template:
            return name == self.name
        pattern = re.sub(r'<[^>]*>', '[^.]+', re.escape(self.name))
        return re.fullmatch(pattern, name) is not None

    def refuses(self, value: Any) -> str | None:
        """Return why ``value`` is refused (out of range, not a choice), or None."""
        if self.kind in ('number', 'integer'):
            if isinstance(value, float) and not math.isfinite(value):
                return f'must be finite, got {value!r}'
            if not self.low <= value <= self.high:
                return f'must be within [{self.low:g}, {self.high:g}], got {value!r}'
        if self.choices is not None and value not in self.choices:
            return f'must be one of {", ".join(self.choices)}, got {value!r}'
        return None


def by_name(spec: Iterable[Param]) -> dict[str, Param]:
    """Return a spec as a dict by name, refusing a name listed twice."""
    named: dict[str, Param] = {}
    for param in spec:
        if param.name in named:
            raise ConfigError(f'parameter {param.name} is listed twice')
        named[param.name] = param
    return named


def defaults(spec: Iterable[Param]) -> dict[str, Any]:
    """Return each parameter's default by name."""
    return {p.name: p.default for p in spec}


def check_values(spec: Iterable[Param], values: Mapping[str, Any]) -> None:
    """Raise ConfigError, naming the first, for any value the spec refuses.

    Only the names present in both are checked: a settings dataclass passes its fields.
    """
    for param in spec:
        if param.name in values:
            reason = param.refuses(values[param.name])
            if reason:
                raise ConfigError(f'{param.name} {reason}')


def _shown(value: Any) -> str:
    if isinstance(value, str):
        return f'`{value}`' if value else "`''`"
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, float):
        return f'{value:g}'
    if isinstance(value, (list, tuple)):
        return '`[' + ', '.join(str(v) for v in value) + ']`'
    return str(value)


def markdown_table(spec: Iterable[Param]) -> str:
    """Return the spec as a Markdown table: name, type, default, accepted, when, what."""
    lines = ['| parameter | type | default | accepts | set | what |',
             '|---|---|---|---|---|---|']
    for p in spec:
        if p.kind in ('number', 'integer'):
            accepts = f'{p.low:g} to {p.high:g}'
        elif p.choices:
            accepts = ', '.join(f'`{c}`' for c in p.choices)
        else:
            accepts = ''
        when = 'at start' if p.read_only else 'any time'
        what = p.description.replace('|', '\\|')
        lines.append(f'| `{p.name}` | {p.kind} | {_shown(p.default)} | {accepts} | {when} '
                     f'| {what} |')
    return '\n'.join(lines) + '\n'


#: The lines around a generated table in a doc: ``<!-- parameters: NAME -->`` ... end.
TABLE_START = '<!-- parameters: {} (generated by tools/param_tables.py; edit the code) -->'
TABLE_END = '<!-- end of parameters -->'


def table_block(node: str, spec: Iterable[Param]) -> str:
    """Return a node's generated table with the marker lines around it."""
    return f'{TABLE_START.format(node)}\n{markdown_table(spec)}{TABLE_END}'


def documented_block(text: str, node: str) -> str | None:
    """Return the generated block for ``node`` in a doc's text, markers included, or None."""
    start = text.find(TABLE_START.format(node))
    if start < 0:
        return None
    end = text.find(TABLE_END, start)
    return None if end < 0 else text[start:end + len(TABLE_END)]


def documented_names(block: str) -> list[str]:
    """Return the parameter names of a documented table, in order."""
    return re.findall(r'^\| `([^`]+)` \|', block, flags=re.MULTILINE)
