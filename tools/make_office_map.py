#!/usr/bin/env python3
"""Write the demo office floor as a map_server map (deterministic: no randomness).

    .venv/bin/python tools/make_office_map.py            # config/maps/office.{pgm,yaml}
    .venv/bin/python tools/make_office_map.py --out-dir /tmp/maps --name office

20 m x 20 m at 0.05 m/cell (400 x 400 cells), origin (-1, -1): outer walls 0.2 m thick,
a 2 m wide corridor along x at y = 8..10, four rooms below it and three above, each with
a doorway of 1.0-1.2 m onto the corridor (and one between two lower rooms), inner walls
0.15 m thick, a few desks and pillars. Every wall edge lies on a cell edge.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from density_planner_ros.core.world.occupancy import OccupancyMap, write_map_yaml

ROOT = Path(__file__).resolve().parents[1]
RESOLUTION = 0.05
ORIGIN = (-1.0, -1.0, 0.0)
SIZE = 400                                 #: cells per side
OUTER, INNER = 0.2, 0.15                   #: wall thickness [m]
CORRIDOR = (8.0, 10.0)                     #: y range of the corridor [m]
LOWER_DIVIDERS = (4.0, 8.5, 13.5)          #: x of the walls between the lower rooms
UPPER_DIVIDERS = (6.0, 12.0)               #: ... and the upper rooms
#: doorways onto the corridor: (x from, x to) in the lower and the upper corridor wall
LOWER_DOORS = ((1.0, 2.0), (6.0, 7.1), (10.5, 11.7), (15.5, 16.5))
UPPER_DOORS = ((2.5, 3.6), (8.5, 9.5), (14.8, 16.0))
#: a doorway between the two right lower rooms: y range in the wall at x = 13.5
SIDE_DOOR = (2.0, 3.0)
#: desks and pillars (x0, y0, x1, y1)
FURNITURE = ((1.0, 14.0, 2.6, 14.8), (4.0, 16.0, 4.4, 16.4), (10.0, 3.0, 11.2, 3.6),
             (15.0, 13.0, 15.4, 13.4), (5.5, 2.0, 6.1, 2.6), (16.0, 4.5, 17.6, 5.3))


def office_map() -> OccupancyMap:
    occ = np.zeros((SIZE, SIZE), dtype=bool)

    def cell(x: float, axis: int) -> int:
        return int(round((x - ORIGIN[axis]) / RESOLUTION))

    def box(x0: float, y0: float, x1: float, y1: float, value: bool = True) -> None:
        occ[cell(y0, 1):cell(y1, 1), cell(x0, 0):cell(x1, 0)] = value

    lo, hi = ORIGIN[0], ORIGIN[0] + SIZE * RESOLUTION
    for x0, y0, x1, y1 in ((lo, lo, hi, lo + OUTER), (lo, hi - OUTER, hi, hi),
                           (lo, lo, lo + OUTER, hi), (hi - OUTER, lo, hi, hi)):
        box(x0, y0, x1, y1)
    (c0, c1), inside_lo, inside_hi = CORRIDOR, lo + OUTER, hi - OUTER
    box(inside_lo, c0 - INNER, inside_hi, c0)
    box(inside_lo, c1, inside_hi, c1 + INNER)
    for x in LOWER_DIVIDERS:
        box(x, inside_lo, x + INNER, c0 - INNER)
    for x in UPPER_DIVIDERS:
        box(x, c1 + INNER, x + INNER, inside_hi)
    for x0, x1 in LOWER_DOORS:
        box(x0, c0 - INNER, x1, c0, False)
    for x0, x1 in UPPER_DOORS:
        box(x0, c1, x1, c1 + INNER, False)
    box(LOWER_DIVIDERS[2], SIDE_DOOR[0], LOWER_DIVIDERS[2] + INNER, SIDE_DOOR[1], False)
    for f in FURNITURE:
        box(*f)
    return OccupancyMap(occ, RESOLUTION, ORIGIN)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out-dir", type=Path, default=ROOT / "config" / "maps",
                        help="directory of the map (default: config/maps)")
    parser.add_argument("--name", default="office", help="file stem (default: office)")
    args = parser.parse_args(argv)
    args.out_dir.mkdir(parents=True, exist_ok=True)
    yaml_path = args.out_dir / f"{args.name}.yaml"
    write_map_yaml(office_map(), yaml_path, f"{args.name}.pgm")
    print(f"wrote {yaml_path} and {args.name}.pgm ({SIZE} x {SIZE} cells at {RESOLUTION} m)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
