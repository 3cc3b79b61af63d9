#!/usr/bin/env python3
"""Draw docs/deployment.png: the suite split over the rig's computer and a lab workstation.

Which nodes run where is the suite description's (softgrip_ros/bringup/description.py,
``NodeSpec.side``); what crosses the network and what each side does when it goes quiet are
docs/DEPLOYMENT.md's, which explains the picture. Only matplotlib:
``.venv/bin/python tools/deployment_diagram.py [OUT.png]`` writes a 1600 x 810 px image.
"""

from __future__ import annotations

from pathlib import Path
import sys

from matplotlib.figure import Figure
from matplotlib.patches import FancyArrowPatch, FancyBboxPatch

from softgrip_ros.bringup.description import ESTIMATOR, FAKE_NODES, fake_suite, on_side

ROOT = Path(__file__).resolve().parent.parent
OUT = ROOT / 'docs' / 'deployment.png'

# Okabe-Ito colours, told apart by most colour-blind readers too.
FORCE_PATH = '#D55E00'
DATA = '#0072B2'
COMMANDS = '#009E73'
RIG_FILL = '#FBE9DD'
WORKSTATION_FILL = '#E3EEF8'
NODE_FILL = '#FFFFFF'
BOARD_FILL = '#F3F3F3'


def box(ax, x0, y0, x1, y1, fill, title='', lines=(), bold=True, size=11) -> None:
    """Draw a rounded box with a title on top and lines of notes under it."""
    ax.add_patch(FancyBboxPatch((x0, y0), x1 - x0, y1 - y0,
                                boxstyle='round,pad=0,rounding_size=10', fc=fill, ec='#333333',
                                lw=1.5, zorder=2))
    if title:
        ax.text((x0 + x1) / 2, y1 - 10, title, ha='center', va='top', fontsize=size,
                fontweight='bold' if bold else 'normal', zorder=5)
    for i, line in enumerate(lines):
        ax.text((x0 + x1) / 2, y1 - 34 - 17 * i, line, ha='center', va='top', fontsize=9.5,
                color='#333333', zorder=5)


def arrow(ax, start, end, colour, both=False) -> None:
    """Draw an arrow from ``start`` to ``end`` (a head at each end when ``both``)."""
    ax.add_patch(FancyArrowPatch(start, end, arrowstyle='<|-|>' if both else '-|>',
                                 mutation_scale=14, lw=2.0, color=colour, zorder=3))


def draw(out: Path) -> None:
    """Draw the picture into ``out``."""
    fig = Figure(figsize=(16, 8.1), dpi=100)
    ax = fig.add_axes((0, 0, 1, 1))
    ax.set_xlim(0, 1600)
    ax.set_ylim(90, 900)
    ax.axis('off')
    specs = fake_suite('/run', nodes=(*FAKE_NODES, ESTIMATOR))
    rig_nodes = [s.name for s in on_side(specs, 'rig') if s.role != 'rig']
    ax.text(800, 880, 'softgrip_ros on two computers: the force path never crosses the network',
            ha='center', va='top', fontsize=16, fontweight='bold')

    # The boards, wired to the rig's computer by USB (or the fake rig's ptys on it).
    box(ax, 20, 250, 200, 650, BOARD_FILL, 'boards', ['IMU bridge', 'HX711 board x2',
                                                        'motor driver x2', '', 'USB serial,',
                                                        'I2C on the rig', "computer's pins",
                                                        '', '(fake rig: ptys)'])
    # The rig's computer and its nodes.
    box(ax, 250, 110, 700, 830, RIG_FILL, "the rig's computer  (softgrip up --side rig)")
    rows = {'imu_driver': 720, 'grasp_load_cell': 600, 'push_load_cell': 480,
            'grasp_force_controller': 360, 'push_force_controller': 240}
    assert set(rows) == set(rig_nodes), rig_nodes  # the description and the picture agree
    for name, y in rows.items():
        box(ax, 290, y - 40, 540, y + 40, NODE_FILL, name, bold=False, size=10.5)
        arrow(ax, (200, y), (290, y), FORCE_PATH if 'controller' in name or 'cell' in name
              else DATA, both=True)
    for (cell, controller), x in zip((('grasp_load_cell', 'grasp_force_controller'),
                                      ('push_load_cell', 'push_force_controller')), (570, 610)):
        ax.plot([540, x, x], [rows[cell], rows[cell], rows[controller] + 10], color=FORCE_PATH,
                lw=2.0, zorder=3)
        arrow(ax, (x, rows[controller] + 10), (540, rows[controller] + 10), FORCE_PATH)
    ax.text(475, 170, 'force path: sample -> loop -> motor, 500 Hz,\nstale_timeout 0.1 s: '
            'local only', ha='center', va='center', fontsize=10, color=FORCE_PATH)

    # The network.
    box(ax, 730, 110, 900, 830, '#FFFFFF', '', [])
    ax.text(815, 800, 'Ethernet', ha='center', va='top', fontsize=12, fontweight='bold')
    ax.text(815, 160, 'same ROS_DOMAIN_ID;\ndiscovery SUBNET\nor ROS_STATIC_PEERS', ha='center',
            va='center', fontsize=9.5)

    # The workstation.
    box(ax, 920, 110, 1580, 830, WORKSTATION_FILL, 'the workstation  (softgrip up --side '
        'workstation)')
    box(ax, 990, 620, 1300, 720, NODE_FILL, ESTIMATOR, ['pose and inferred F1'], bold=False,
        size=10.5)
    box(ax, 990, 430, 1300, 560, NODE_FILL, 'softgrip trial run', ['runner + recorder (bag)',
                                                                   'setpoints again every 0.25 s'],
        bold=False, size=10.5)
    box(ax, 990, 260, 1300, 370, NODE_FILL, 'softgrip dashboard', ['browser, e-stop button'],
        bold=False, size=10.5)
    for start, end, colour, label in (
            ((700, 700), (990, 670), DATA, 'IMU 1 kHz, forces 80 Hz'),
            ((700, 560), (990, 530), DATA, 'loop states 500 Hz,\nfaults, diagnostics'),
            ((990, 460), (700, 380), COMMANDS, 'setpoints, ~/enable,\ne-stop'),
            ((990, 300), (700, 260), COMMANDS, 'e-stop, ~/enable')):
        arrow(ax, start, end, colour)
        ax.text(815, (start[1] + end[1]) / 2 + 14, label, ha='center', va='bottom',
                fontsize=9.5, color=colour, zorder=5,
                bbox={'boxstyle': 'round,pad=0.2', 'fc': '#FFFFFF', 'ec': 'none'})

    # The partition policy, as the rig's side keeps it on its own.
    ax.text(1250, 200, 'When the network goes (docs/DEPLOYMENT.md):\n'
            'grasp: holds its setpoint (setpoint_timeout 0)\n'
            'push: to 0 N after 1 s without a setpoint\n'
            'runner: attempt lost after 1 s of silence, made safe, retried',
            ha='center', va='center', fontsize=10.5, color='#333333',
            bbox={'boxstyle': 'round', 'fc': '#FFFFFF', 'ec': '#999999'})
    fig.savefig(out)


if __name__ == '__main__':
    draw(Path(sys.argv[1]) if len(sys.argv) > 1 else OUT)
