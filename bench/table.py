"""The one table `make bench` prints: a row per figure, our value beside its baseline and goal.

Every benchmark module offers ``rows(results) -> list[Row]`` over the JSON it writes, so the
table is built from the same numbers each benchmark prints on its own. A row's goal is one of:

* ``('<=', v)`` or ``('>=', v)``: on our value itself (an issue's absolute target);
* ``('ratio<=', v)`` or ``('ratio>=', v)``: on our value over the baseline's;
* ``('extra<=', v)``: on our value less the baseline's (what we add to bare rclpy);
* ``None``: a figure reported for its own sake (memory, CPU of one node).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
import math

GOAL_KINDS = ('<=', '>=', 'ratio<=', 'ratio>=', 'extra<=')


@dataclass(frozen=True)
class Row:
    """One figure of the table, and whether it meets its goal."""

    issue: int
    metric: str
    unit: str
    ours: float
    baseline: float | None = None
    baseline_name: str = ''
    goal: tuple[str, float] | None = None

    def __post_init__(self) -> None:
        if self.goal is not None and self.goal[0] not in GOAL_KINDS:
            raise ValueError(f'unknown goal kind {self.goal[0]!r} (one of {GOAL_KINDS})')
        if self.goal is not None and self.goal[0] != '<=' and self.goal[0] != '>=' \
                and self.baseline is None:
            raise ValueError(f'{self.metric}: a goal on the baseline needs a baseline')

    @property
    def ratio(self) -> float | None:
        """Our value over the baseline's; None without a baseline or when it is zero."""
        if self.baseline is None or self.baseline == 0.0 or math.isnan(self.baseline):
            return None
        return self.ours / self.baseline

    @property
    def judged(self) -> float | None:
        """The number the goal is on: ours, the ratio, or ours less the baseline."""
        if self.goal is None:
            return None
        kind = self.goal[0]
        if kind in ('<=', '>='):
            return self.ours
        if kind.startswith('ratio'):
            return self.ratio
        return self.ours - self.baseline

    @property
    def met(self) -> bool | None:
        """Whether the goal is met; None for a row without a goal."""
        judged = self.judged
        if self.goal is None:
            return None
        if judged is None or not math.isfinite(judged):
            return False
        return judged <= self.goal[1] if self.goal[0].endswith('<=') else judged >= self.goal[1]

    def goal_text(self) -> str:
        """Return the goal as printed, e.g. '<= 20 us' or 'ratio <= 1.5'."""
        if self.goal is None:
            return '-'
        kind, value = self.goal
        op = kind[-2:]
        if kind.startswith('ratio'):
            return f'ratio {op} {value:g}'
        if kind == 'extra<=':
            return f'<= bare + {value:g} {self.unit}'
        return f'{op} {value:g} {self.unit}'

    def shortfall(self) -> str:
        """Return by how much an unmet goal is missed ('' when met or without a goal)."""
        if self.met is not False or self.judged is None:
            return ''
        judged, value = self.judged, self.goal[1]
        if value == 0:
            return f'{judged:+.3g}'
        return f'{judged / value:.2f}x the goal'

    def as_dict(self) -> dict:
        """Return the row for results.json, its derived fields included."""
        d = asdict(self)
        d.update(goal_spec=None if self.goal is None else list(self.goal),
                 goal=self.goal_text(), ratio=self.ratio, met=self.met,
                 shortfall=self.shortfall())
        return d


def number(value: float | None) -> str:
    """Format a figure in about four significant digits; '-' for none."""
    if value is None:
        return '-'
    if value == 0 or 0.01 <= abs(value) < 100000:
        return f'{value:.4g}'
    return f'{value:.3g}'


def cells(row: Row) -> tuple[str, ...]:
    """Return a row's printed cells: issue, metric, ours, baseline, ratio, goal, met."""
    baseline = '-' if row.baseline is None else f'{number(row.baseline)} ({row.baseline_name})'
    met = {None: '-', True: 'yes', False: 'NO'}[row.met]
    if row.shortfall():
        met += f' ({row.shortfall()})'
    ratio = row.ratio
    return (f'#{row.issue}', row.metric, f'{number(row.ours)} {row.unit}', baseline,
            '-' if ratio is None else f'{ratio:.3g}', row.goal_text(), met)


HEADINGS = ('issue', 'metric', 'ours', 'baseline (same run)', 'ratio', 'goal', 'met')


def text_table(rows: list[Row]) -> str:
    """Return the rows as an aligned text table."""
    table = [HEADINGS, *(cells(r) for r in rows)]
    widths = [max(len(line[i]) for line in table) for i in range(len(HEADINGS))]
    lines = ['  '.join(c.ljust(w) for c, w in zip(line, widths)).rstrip() for line in table]
    lines.insert(1, '  '.join('-' * w for w in widths))
    return '\n'.join(lines)


def markdown_table(rows: list[Row]) -> str:
    """Return the rows as a Markdown table (for docs/BENCH.md)."""
    lines = ['| ' + ' | '.join(HEADINGS) + ' |', '|' + '---|' * len(HEADINGS)]
    lines += ['| ' + ' | '.join(c.replace('|', '/') for c in cells(r)) + ' |' for r in rows]
    return '\n'.join(lines)


def from_dict(d: dict) -> Row:
    """Return the row that :meth:`Row.as_dict` wrote (for docs/BENCH.md from results.json)."""
    goal = None if d.get('goal_spec') is None else (d['goal_spec'][0], d['goal_spec'][1])
    # Strict JSON has no NaN: a figure that could not be measured was written as null.
    ours = math.nan if d['ours'] is None else d['ours']
    baseline = d.get('baseline')
    if baseline is None and goal is not None and goal[0] not in ('<=', '>='):
        baseline = math.nan
    return Row(d['issue'], d['metric'], d['unit'], ours, baseline, d.get('baseline_name', ''),
               goal)
