#!/usr/bin/env python3
"""One-off converter: the authors' VacuumCleaner XML maps -> lfo's ASCII maps (src/lfo_sim/lfo_sim/maps/).

Run once; its output is committed, and nothing in lfo reads the XML at run time. Usage::

    PYTHONPATH=src/lfo_sim python scripts/convert_maps.py [XML_DIR] [OUT_DIR]

defaults: /work/shared/reference/maps and src/lfo_sim/lfo_sim/maps.

The authors' frame (santiontanon/LfODSRepository, domains/VacuumCleaner/simulator/maps/, GPL-3.0): ``<map dx dy>``
is the interior size in cells, the border outside it a wall; every object gives its CENTRE (x, y) and its size
(``square dx dy``), so it covers cells ``x - dx/2 .. x + dx/2 - 1`` (obstacle at 4,4 size 4 -> cells 2..5; dirt at
6.5,1.5 size 1 -> cell 6,1); y grows DOWNWARD. Ours is REP 103: y grows up, so the authors' cell (ax, ay) is our
(ax, dy - 1 - ay), and the vacuum's position is its lower-left covered cell.
"""

from __future__ import annotations

import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from lfo_sim.maps import MapSpec, format_map, parse_map

CREDIT = "converted from the LfODSRepository VacuumCleaner maps ({file}), GPL-3.0, by S. Ontañón"
#: Dirt counts stated by the task (and the reference README); the conversion is refused if they differ.
EXPECTED_DIRT = {"8x8": 2, "8x8-2": 2, "8x8-3": 2, "8x8-4": 4, "8x8-5": 3, "32x32": 7, "32x32-2": 7}


def _cells(obj: ET.Element) -> list[tuple[int, int]]:
    """Authors' cells (ax, ay) covered by an object, from its centre and square size."""
    cx, cy = float(obj.findtext("x")), float(obj.findtext("y"))
    sq = obj.find("shape/square")
    sx, sy = float(sq.get("dx")), float(sq.get("dy"))
    x0, y0 = cx - sx / 2, cy - sy / 2
    if not (x0.is_integer() and y0.is_integer() and sx.is_integer() and sy.is_integer()):
        raise ValueError(f"object {obj.tag} id={obj.get('id')} is not cell-aligned: centre {cx},{cy} size {sx}x{sy}")
    return [(int(x0) + i, int(y0) + j) for j in range(int(sy)) for i in range(int(sx))]


def convert(xml_path: Path) -> MapSpec:
    """The MapSpec of one authors' XML file (name = file name without ``discrete-``)."""
    root = ET.parse(xml_path).getroot()
    m = root.find("map")
    width, height = int(m.get("dx")), int(m.get("dy"))

    def ours(c: tuple[int, int]) -> tuple[int, int]:
        ax, ay = c
        if not (0 <= ax < width and 0 <= ay < height):
            raise ValueError(f"{xml_path.name}: cell {c} outside the {width}x{height} map")
        return ax, height - 1 - ay

    obstacle = np.zeros((width, height), dtype=bool)
    dirt: set[tuple[int, int]] = set()
    vacuum: list[tuple[int, int]] = []
    for obj in root.find("objects"):
        cells = [ours(c) for c in _cells(obj)]
        if obj.tag == "obstacle":
            for x, y in cells:
                obstacle[x, y] = True
        elif obj.tag == "dirt":
            dirt.update(cells)
        elif obj.tag == "vacuum":
            if vacuum:
                raise ValueError(f"{xml_path.name}: more than one vacuum")
            vacuum = cells
        else:
            raise ValueError(f"{xml_path.name}: unknown object <{obj.tag}>")
    size = int(round(len(vacuum) ** 0.5))
    if not vacuum or size * size != len(vacuum):
        raise ValueError(f"{xml_path.name}: vacuum is not a square")
    start = (min(x for x, _ in vacuum), min(y for _, y in vacuum))
    name = xml_path.stem.removeprefix("discrete-")
    return MapSpec(name=name, width=width, height=height, obstacle=obstacle, dirt=frozenset(dirt), start=start,
                   vacuum_size=size, credit=CREDIT.format(file=xml_path.name))


def main(argv: list[str]) -> int:
    xml_dir = Path(argv[1]) if len(argv) > 1 else Path("/work/shared/reference/maps")
    out_dir = Path(argv[2]) if len(argv) > 2 else Path(__file__).resolve().parents[1] / "src/lfo_sim/lfo_sim/maps"
    out_dir.mkdir(parents=True, exist_ok=True)
    files = sorted(xml_dir.glob("discrete-*.xml"))
    if not files:
        print(f"no discrete-*.xml in {xml_dir}", file=sys.stderr)
        return 1
    for f in files:
        spec = convert(f)
        want = EXPECTED_DIRT.get(spec.name)
        if want is not None and len(spec.dirt) != want:
            raise SystemExit(f"{f.name}: {len(spec.dirt)} dirt cells, expected {want}")
        text = format_map(spec)
        if parse_map(text, spec.name) != spec:
            raise SystemExit(f"{f.name}: the ASCII form does not round-trip")
        (out_dir / f"{spec.name}.txt").write_text(text, encoding="utf-8")
        print(f"{f.name} -> {spec.name}.txt: {spec.width}x{spec.height}, vacuum {spec.vacuum_size}, "
              f"start {spec.start}, {len(spec.dirt)} dirt, {int(spec.obstacle.sum())} obstacle cells")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv))
