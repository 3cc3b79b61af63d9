#!/usr/bin/env python3
"""Draw docs/wiring.png: how the rig's boards, amplifiers, drivers and IMU are wired.

The pins are the firmware's defaults (firmware/*/*.ino, docs/FIRMWARE.md) and the IMU's I2C
settings are config/imu.yaml's; docs/HARDWARE.md explains the picture. Only matplotlib (and
numpy): ``.venv/bin/python tools/wiring_diagram.py [OUT.png]`` writes a 1600 x 1000 px image.
"""

from __future__ import annotations

from pathlib import Path
import sys

from matplotlib.figure import Figure
from matplotlib.patches import FancyBboxPatch, Rectangle
import numpy as np

ROOT = Path(__file__).resolve().parent.parent
OUT = ROOT / 'docs' / 'wiring.png'

# Okabe-Ito colours, told apart by most colour-blind readers too.
SIGNAL = '#0072B2'
CLOCK = '#E69F00'
I2C = '#009E73'
POWER = '#D55E00'
GROUND = '#000000'
MOTOR = '#CC79A7'
USB = '#555555'
BOARD_FILL = '#DCEBF7'
PART_FILL = '#F3F3F3'
HOST_FILL = '#E8F4E8'

# Columns, in pixels of the 1600 x 1000 image (y grows upwards).
HOST = (20, 250)
BOARD = (340, 590)
PART = (790, 1000)
FAR = (1150, 1340)


def box(ax, x0, x1, y0, y1, title, fill, lines=(), stack=False, lines_y=None):
    """Draw a part as a rounded box, its title on top and notes under it (or at lines_y)."""
    if stack:  # two identical boards: a second box peeks out behind the first
        ax.add_patch(FancyBboxPatch((x0 + 8, y0 - 8), x1 - x0, y1 - y0,
                                    boxstyle='round,pad=0,rounding_size=8', fc=fill,
                                    ec='#333333', lw=1.2, zorder=1))
    ax.add_patch(FancyBboxPatch((x0, y0), x1 - x0, y1 - y0,
                                boxstyle='round,pad=0,rounding_size=8', fc=fill, ec='#333333',
                                lw=1.6, zorder=2))
    ax.text((x0 + x1) / 2, y1 - 8, title, ha='center', va='top', fontsize=12,
            fontweight='bold', zorder=5)
    top = y1 - 30 if lines_y is None else lines_y
    for i, line in enumerate(lines):
        ax.text((x0 + x1) / 2, top - 16 * i, line, ha='center', va='top', fontsize=9.5,
                color='#333333', zorder=5)


def pin(ax, x, y, label, side):
    """Draw a pin on a box edge at (x, y), its name inside the box ('left' or 'right' edge)."""
    ax.add_patch(Rectangle((x - 4, y - 4), 8, 8, fc='white', ec='#333333', lw=1.0, zorder=6))
    inside = -10 if side == 'right' else 10
    ax.text(x + inside, y, label, ha='right' if side == 'right' else 'left', va='center',
            fontsize=10.5, family='monospace', zorder=6)


def wire(ax, x0, x1, y, color, label='', dashed=False, width=2.2, label_at=0.5):
    """Draw a horizontal wire with its label above it."""
    ax.plot([x0, x1], [y, y], color=color, lw=width, ls='--' if dashed else '-',
            solid_capstyle='butt', zorder=3)
    if label:
        ax.text(x0 + (x1 - x0) * label_at, y + 4, label, ha='center', va='bottom',
                fontsize=9.5, color=color, zorder=4,
                bbox={'fc': 'white', 'ec': 'none', 'pad': 0.6, 'alpha': 0.9})


def connect(ax, left, right, pairs, x_pins):
    """Wire the right-edge pins of one box to the left-edge pins of the next.

    ``pairs`` holds (y, left pin, right pin, colour, label), and optionally where along the
    wire its label sits (0 to 1); ``x_pins`` is (x of the left box's right edge, x of the
    right box's left edge).
    """
    xa, xb = x_pins
    for y, a, b, color, label, *at in pairs:
        wire(ax, xa, xb, y, color, label, label_at=at[0] if at else 0.5)
        if a:
            pin(ax, xa, y, a, 'right')
        if b:
            pin(ax, xb, y, b, 'left')


def resistor(ax, x, y_top, y_bottom, label_lines):
    """Draw a vertical resistor from y_top down to y_bottom, with its label to the left."""
    body_top, body_bottom = y_top - 14, y_bottom + 14
    zig_y = np.linspace(body_top, body_bottom, 9)
    zig_x = x + np.array([0, 7, -7, 7, -7, 7, -7, 7, 0])
    ax.plot([x, x], [y_top, body_top], color=GROUND, lw=1.6, zorder=4)
    ax.plot(zig_x, zig_y, color=GROUND, lw=1.6, zorder=4)
    ax.plot([x, x], [body_bottom, y_bottom], color=GROUND, lw=1.6, zorder=4)
    for y in (y_top, y_bottom):
        ax.plot(x, y, 'o', color=GROUND, ms=5, zorder=5)
    for i, line in enumerate(label_lines):
        ax.text(x - 14, (y_top + y_bottom) / 2 + 9 - 17 * i, line, ha='right', va='center',
                fontsize=9.5, zorder=5)


def switch(ax, x, y, label):
    """Draw an open switch on a horizontal wire at x (the gap from x - 16 to x + 16)."""
    ax.plot([x - 16, x + 14], [y, y + 16], color=GROUND, lw=2.0, zorder=5)
    ax.add_patch(Rectangle((x - 17, y - 3), 34, 6, fc='white', ec='none', zorder=4))
    for end in (x - 16, x + 16):
        ax.plot(end, y, 'o', color=GROUND, ms=5, mfc='white', zorder=6)
    ax.text(x, y + 24, label, ha='center', va='bottom', fontsize=9.5, fontweight='bold',
            color='#B00000', zorder=6)


def row_title(ax, y, text):
    """Write a row's heading across the boards' and parts' columns."""
    ax.text(BOARD[0] - 10, y, text, ha='left', va='bottom', fontsize=13, fontweight='bold',
            color='#1A1A1A')


def host(ax, usb_rows, i2c_y):
    """Draw the computer with its USB lines to the boards and its I2C header's place."""
    x0, x1 = HOST
    box(ax, x0, x1, 30, 960, 'Linux computer', HOST_FILL,
        ('ROS 2 Jazzy, softgrip_ros', 'one USB port per board', '(a hub is fine)'))
    ax.text((x0 + x1) / 2, 680, 'USB serial ports,\nby their udev names:\n/dev/softgrip/<name>',
            ha='center', va='center', fontsize=10, color='#333333', zorder=5)
    for y, name in usb_rows:
        ax.text(x1 - 8, y + 5, name, ha='right', va='bottom', fontsize=10, family='monospace',
                zorder=6)
        ax.plot([x1 - 150, BOARD[0]], [y, y], color=USB, lw=3.2, zorder=3)
        ax.text((x1 + BOARD[0]) / 2, y - 5, 'USB', ha='center', va='top', fontsize=9,
                color=USB)
    ax.text((x0 + x1) / 2, i2c_y, 'I2C header\n(option B,\nright)', ha='center',
            va='center', fontsize=10, color=I2C, fontweight='bold')


def load_cell_row(ax):
    """Draw the load-cell boards: an HX711 on D2, D3 and D5, the bridge on the HX711."""
    row_title(ax, 958, 'Load cells: firmware/load_cell_board, one board per HX711 (x2: grasp, '
                       'push)')
    ys = (890, 859, 822, 794, 766, 738)
    box(ax, *BOARD, 700, 945, 'Arduino Uno / Nano', BOARD_FILL,
        ('load_cell_board', 'D13 LED, D12 timing'), stack=True)
    box(ax, *PART, 700, 945, 'HX711', PART_FILL, ('channel A, gain 128',))
    connect(ax, BOARD, PART, (
        (ys[0], 'D2', 'DOUT', SIGNAL, 'DOUT'),
        (ys[2], 'D3', 'SCK', CLOCK, 'SCK (shared)', 0.3),
        (ys[3], 'D5', 'RATE', SIGNAL, 'RATE: high = 80 SPS'),
        (ys[4], '5V', 'VCC', POWER, '5 V'),
        (ys[5], 'GND', 'GND', GROUND, 'GND'),
    ), (BOARD[1], PART[0]))
    # The second cell of a CELL_COUNT=2 board: a dashed stub to another HX711.
    wire(ax, BOARD[1], BOARD[1] + 60, ys[1], SIGNAL, dashed=True)
    pin(ax, BOARD[1], ys[1], 'D4', 'right')
    ax.text(BOARD[1] + 66, ys[1], 'DOUT, 2nd HX711\n(CELL_COUNT=2)', ha='left',
            va='center', fontsize=8.5, color=SIGNAL)
    box(ax, *FAR, 700, 945, 'Load cell', PART_FILL,
        ('strain-gauge bridge', 'in the force path', 'colours vary: see', "the cell's sheet"))
    connect(ax, PART, FAR, (
        (ys[2], 'E+', 'E+', POWER, 'excitation +'),
        (ys[3], 'E-', 'E-', GROUND, 'excitation -'),
        (ys[4], 'A+', 'S+', SIGNAL, 'signal +'),
        (ys[5], 'A-', 'S-', SIGNAL, 'signal -'),
    ), (PART[1], FAR[0]))


def motor_row(ax):
    """Draw the motor-driver boards: PWM on D9, DIR on D8, a pull-down at the driver."""
    row_title(ax, 660, 'Linear motors: firmware/motor_driver_board (x2: grasp, push)')
    y_dir, y_pwm, y_gnd = 595, 545, 445
    box(ax, *BOARD, 410, 648, 'Arduino Uno / Nano', BOARD_FILL,
        ('motor_driver_board', 'D13 LED, D12 timing'), stack=True)
    ax.text((BOARD[0] + BOARD[1]) / 2 - 10, 495, 'MOTOR_COUNT=2: motor 1\non D10 (PWM), D7 (DIR)',
            ha='center', va='center', fontsize=9, color='#333333', zorder=5)
    box(ax, *PART, 410, 648, 'Motor driver', PART_FILL, ('H-bridge,', 'PWM + DIR in'),
        lines_y=535)
    connect(ax, BOARD, PART, (
        (y_dir, 'D8', 'DIR', SIGNAL, 'DIR: high = negative'),
        (y_pwm, 'D9', 'PWM', SIGNAL, 'PWM 20 kHz (Timer1)'),
        (y_gnd, 'GND', 'GND', GROUND, 'GND (shared)', 0.35),
    ), (BOARD[1], PART[0]))
    resistor(ax, PART[0] - 40, y_pwm, y_gnd, ('10 kOhm', 'pull-down', 'at the driver'))
    # The power side: motor, supply, and the hardware e-stop in the supply line.
    box(ax, *FAR, 560, 648, 'Linear motor', PART_FILL, ())
    connect(ax, PART, FAR, (
        (605, 'M+', '', MOTOR, 'motor +'),
        (575, 'M-', '', MOTOR, 'motor -'),
    ), (PART[1], FAR[0]))
    box(ax, *FAR, 410, 520, 'Motor supply', PART_FILL, ("the driver's rating",))
    wire(ax, PART[1], FAR[0], 490, POWER, 'V+', width=2.6, label_at=0.2)
    pin(ax, PART[1], 490, 'V+', 'right')
    wire(ax, PART[1], FAR[0], 440, GROUND, 'GND', width=2.6, label_at=0.2)
    pin(ax, PART[1], 440, 'GND', 'right')
    switch(ax, (PART[1] + FAR[0]) / 2 + 30, 490, 'E-STOP')


def imu_rows(ax):
    """Draw the IMU two ways: behind the IMU bridge (A), or on the computer's own bus (B)."""
    row_title(ax, 345, 'IMU, option A: firmware/imu_bridge over USB (imu.transport: serial)')
    ys = (274, 242, 210, 178, 146, 114)
    box(ax, *BOARD, 40, 330, 'Arduino Uno / Nano', BOARD_FILL,
        ('imu_bridge', 'D13 LED, D12 timing'))
    box(ax, *PART, 40, 330, 'MPU6050', PART_FILL, ('on the cube',))
    connect(ax, BOARD, PART, (
        (ys[0], 'A4', 'SDA', I2C, 'SDA (400 kHz)'),
        (ys[1], 'A5', 'SCL', I2C, 'SCL'),
        (ys[2], 'D2', 'INT', SIGNAL, 'INT: sample stamps'),
        (ys[3], 'GND', 'AD0', GROUND, 'AD0 low: 0x68'),
        (ys[4], '5V', 'VCC', POWER, '5 V or 3.3 V'),
        (ys[5], 'GND', 'GND', GROUND, 'GND'),
    ), (BOARD[1], PART[0]))
    ax.text((BOARD[0] + BOARD[1]) / 2, 70, 'Uno, Nano: SDA = A4,\nSCL = A5',
            ha='center', va='center', fontsize=9, color='#333333', zorder=5)

    # Option B: the chip straight on the computer's I2C bus (a Raspberry Pi's header).
    pi, chip = (1080, 1270), (1400, 1580)
    ax.text(pi[0] - 10, 345, 'IMU, option B: on the I2C bus (transport: i2c)', ha='left',
            va='bottom', fontsize=13, fontweight='bold', color='#1A1A1A')
    box(ax, *pi, 40, 330, 'Pi header', HOST_FILL, ('/dev/i2c-1',))
    box(ax, *chip, 40, 330, 'MPU6050', PART_FILL, ('on the cube',))
    connect(ax, pi, chip, (
        (ys[0], 'pin 3', 'SDA', I2C, 'SDA1'),
        (ys[1], 'pin 5', 'SCL', I2C, 'SCL1'),
        (ys[3], 'pin 9', 'AD0', GROUND, 'AD0 low: 0x68'),
        (ys[4], 'pin 1', 'VCC', POWER, '3.3 V'),
        (ys[5], 'pin 6', 'GND', GROUND, 'GND'),
    ), (pi[1], chip[0]))
    pin(ax, chip[0], ys[2], 'INT', 'left')
    ax.text(chip[0] - 12, ys[2], 'not used', ha='right', va='center', fontsize=9,
            color='#666666')
    ax.text((pi[0] + pi[1]) / 2, 70, '3.3 V logic only', ha='center', va='center',
            fontsize=9, color='#B00000', zorder=5)


def legend(ax):
    """Draw the colours, and the notes that hold for every board."""
    x, y = 1375, 950
    ax.text(x, y, 'Wires', ha='left', va='top', fontsize=12, fontweight='bold')
    for i, (color, name) in enumerate(((SIGNAL, 'logic signal'), (CLOCK, 'clock'),
                                       (I2C, 'I2C'), (POWER, 'power +'), (GROUND, 'ground'),
                                       (MOTOR, 'motor output'), (USB, 'USB cable'))):
        yy = y - 34 - 24 * i
        ax.plot([x, x + 40], [yy, yy], color=color, lw=3)
        ax.text(x + 50, yy, name, ha='left', va='center', fontsize=10)
    notes = ('Every board:', ' USB serial, 500000 baud', ' D13: LED (1 Hz run,',
             '   5 Hz fault)', ' D12: toggles each loop', '   pass (scope it)', ' watchdog on',
             '', 'Pins are the firmware', 'defaults; HX711 pins', 'are -D flags',
             '(FIRMWARE.md)')
    for i, line in enumerate(notes):
        ax.text(x, y - 220 - 17 * i, line, ha='left', va='top', fontsize=10,
                fontweight='bold' if i == 0 else 'normal')


def draw(out: Path) -> None:
    """Draw the whole diagram into ``out``."""
    fig = Figure(figsize=(16, 10), dpi=100)  # no pyplot: no display, no backend to pick
    ax = fig.add_axes((0, 0, 1, 1))
    ax.set_xlim(0, 1600)
    ax.set_ylim(0, 1000)
    ax.axis('off')
    host(ax, ((840, 'load_cell_grasp'), (800, 'load_cell_push'), (560, 'motor_grasp'),
              (520, 'motor_push'), (200, 'imu')), 110)
    load_cell_row(ax)
    motor_row(ax)
    imu_rows(ax)
    legend(ax)
    ax.text(1595, 6, 'softgrip_ros tools/wiring_diagram.py: not yet checked on a physical rig',
            ha='right', va='bottom', fontsize=8.5, color='#666666')
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=100, facecolor='white')


def main(argv: list[str]) -> int:
    """Write the diagram to the path given, or docs/wiring.png."""
    out = Path(argv[1]) if len(argv) > 1 else OUT
    draw(out)
    print(out)
    return 0


if __name__ == '__main__':
    sys.exit(main(sys.argv))
