"""Map format, lookup and the seven converted maps of the paper."""

from __future__ import annotations

import os
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

from lfo_sim.maps import BUILTIN_DIR, MapError, MapSpec, builtin_map_names, format_map, load_map, map_names, parse_map

PAPER_MAPS = {  # name: (width, height, vacuum_size, dirt count)
    "8x8": (8, 8, 1, 2),
    "8x8-2": (8, 8, 1, 2),
    "8x8-3": (8, 8, 1, 2),
    "8x8-4": (8, 8, 1, 4),
    "8x8-5": (8, 8, 1, 3),
    "32x32": (32, 32, 2, 7),
    "32x32-2": (32, 32, 2, 7),
}
#: The authors' maps, in the shared folder beside the repository (``../shared/reference/maps`` from its root).
XML_DIR = Path(__file__).resolve().parents[3].parent / "shared" / "reference" / "maps"

SMALL = """\
name: small
vacuum_size: 1
; a comment
#####
#V..#
#.#*#
#####
"""


def test_builtin_names_in_paper_order():
    assert builtin_map_names() == list(PAPER_MAPS)
    assert [n for n in map_names() if n in PAPER_MAPS] == list(PAPER_MAPS)


@pytest.mark.parametrize("name", list(PAPER_MAPS))
def test_paper_maps_sizes_dirt_vacuum(name):
    w, h, s, ndirt = PAPER_MAPS[name]
    spec = load_map(name)
    assert (spec.name, spec.width, spec.height, spec.vacuum_size, len(spec.dirt)) == (name, w, h, s, ndirt)
    assert spec.obstacle.shape == (w, h)
    assert "Ontañón" in spec.credit and "GPL-3.0" in spec.credit
    assert spec.source.endswith(f"{name}.txt")
    # the committed file is exactly what format_map writes, and parsing it back gives the same spec
    text = (BUILTIN_DIR / f"{name}.txt").read_text(encoding="utf-8")
    assert format_map(spec) == text
    assert parse_map(format_map(spec), name) == spec


def _xml_cells(obj) -> list[tuple[int, int]]:
    cx, cy = float(obj.findtext("x")), float(obj.findtext("y"))
    sq = obj.find("shape/square")
    sx, sy = int(float(sq.get("dx"))), int(float(sq.get("dy")))
    return [(int(cx - sx / 2) + i, int(cy - sy / 2) + j) for i in range(sx) for j in range(sy)]


@pytest.mark.skipif(not XML_DIR.is_dir() and not os.environ.get("CI"),
                    reason="authors' XML maps not present (../shared/reference/maps); required in CI")
@pytest.mark.parametrize("name", list(PAPER_MAPS))
def test_paper_maps_match_authors_xml(name):
    """Independent re-reading of the XML (centre/size, y down) against our y-up cells."""
    root = ET.parse(XML_DIR / f"discrete-{name}.xml").getroot()
    h = int(root.find("map").get("dy"))
    assert int(root.find("map").get("dx")) == load_map(name).width
    spec = load_map(name)
    obst = np.zeros_like(spec.obstacle)
    dirt, vac = set(), set()
    for obj in root.find("objects"):
        cells = {(ax, h - 1 - ay) for ax, ay in _xml_cells(obj)}
        if obj.tag == "obstacle":
            for c in cells:
                obst[c] = True
        elif obj.tag == "dirt":
            dirt |= cells
        else:
            vac |= cells
    assert np.array_equal(obst, spec.obstacle)
    assert dirt == spec.dirt
    assert vac == set(spec.cells_at(spec.start))


def test_readme_examples_of_the_frame():
    """The reference README's examples: obstacle 4,4 size 4 -> cells 2..5; dirt 6.5,1.5 -> cell 6,1; vacuum 7.5,7.5."""
    spec = load_map("8x8-2")
    # authors' y-down row ay is our row 7 - ay
    assert spec.obstacle[2:6, 2:6].all() and spec.obstacle.sum() == 16
    assert (6, 7 - 1) in spec.dirt
    assert spec.start == (7, 0)  # authors' cell (7, 7): bottom-right
    big = load_map("32x32")
    assert big.start == (0, 30)  # authors' cells 0..1 (top-left); our lower-left covered cell is y = 30


def test_parse_small_frame_and_round_trip():
    spec = parse_map(SMALL, "small")
    assert (spec.width, spec.height, spec.start, spec.vacuum_size) == (3, 2, (0, 1), 1)
    assert spec.dirt == frozenset({(2, 0)})  # bottom row is y = 0
    assert spec.obstacle[1, 0] and spec.obstacle.sum() == 1
    assert parse_map(format_map(spec), "small") == spec
    assert hash(parse_map(format_map(spec), "small")) == hash(spec)


def test_size_derived_from_v_square_without_header():
    spec = parse_map("######\n#VV..#\n#VV*.#\n#....#\n######\n", "t")
    assert spec.vacuum_size == 2 and spec.start == (0, 1)


def _err(text: str) -> str:
    with pytest.raises(MapError) as ei:
        parse_map(text, "bad", source="bad.txt")
    return str(ei.value)


@pytest.mark.parametrize(
    "text, where, what",
    [
        ("#####\n#V.x#\n#####\n", "bad.txt:2:4", "unknown character 'x'"),
        ("#####\n#V..#\n#..#\n#####\n", "bad.txt:3:", "ragged rows"),
        ("#####\n#V...\n#####\n", "bad.txt:2:5", "missing border"),
        ("#####\n#V..#\n#.*.#\n##.##\n", "bad.txt:4:3", "missing border"),
        ("#####\n#...#\n#####\n", "bad.txt:1:1", "no vacuum"),
        ("vacuum_size: 2\n#####\n#V..#\n#...#\n#####\n", "bad.txt:3:3", "not a 2x2 square"),
        ("######\n#VV..#\n#V#..#\n######\n", "bad.txt:3:3", "overlaps an obstacle"),
        ("#####\n#V.V#\n#####\n", "bad.txt:2:3", "do not form a square"),
        ("vacuum_size: 1\n#####\n#V.V#\n#####\n", "bad.txt:3:4", "not a 1x1 square"),
        ("name: x\nsize: 3\n#####\n#V..#\n#####\n", "bad.txt:2:1", "unknown header key 'size'"),
        ("name: x\n\n\n", "bad.txt", "no grid"),
    ],
)
def test_parse_errors_say_where(text, where, what):
    msg = _err(text)
    assert msg.startswith(where), msg
    assert what in msg, msg


def test_spec_validation():
    obst = np.zeros((3, 3), dtype=bool)
    with pytest.raises(MapError, match="under the vacuum"):
        MapSpec("t", 3, 3, obst, frozenset({(0, 0)}), (0, 0))
    with pytest.raises(MapError, match="leaves the interior"):
        MapSpec("t", 3, 3, obst, frozenset(), (2, 2), vacuum_size=2)
    obst[1, 1] = True
    with pytest.raises(MapError, match="on an obstacle"):
        MapSpec("t", 3, 3, obst, frozenset({(1, 1)}), (0, 0))
    with pytest.raises(MapError, match="shape"):
        MapSpec("t", 3, 4, obst, frozenset(), (0, 0))


def test_spec_is_immutable():
    spec = load_map("8x8")
    with pytest.raises(ValueError):
        spec.obstacle[0, 0] = True
    with pytest.raises(AttributeError):
        spec.name = "other"  # type: ignore[misc]


def test_load_by_path_and_map_path_drop_in(tmp_path, monkeypatch):
    (tmp_path / "room.txt").write_text(SMALL, encoding="utf-8")
    assert load_map(tmp_path / "room.txt").name == "room"
    assert load_map(str(tmp_path / "room.txt")).width == 3
    other = tmp_path / "other"
    other.mkdir()
    (other / "8x8.txt").write_text(SMALL, encoding="utf-8")  # LFO_MAP_PATH may override a built-in
    monkeypatch.setenv("LFO_MAP_PATH", f"{tmp_path}{os.pathsep}{other}")
    assert "room" in map_names() and "8x8" in map_names()
    assert load_map("room").source == str(tmp_path / "room.txt")
    assert load_map("8x8").width == 3
    monkeypatch.delenv("LFO_MAP_PATH")
    assert "room" not in map_names()
    assert load_map("8x8").width == 8


def test_bad_file_in_map_path_reports_its_location(tmp_path, monkeypatch):
    (tmp_path / "broken.txt").write_text("#####\n#V.?#\n#####\n", encoding="utf-8")
    monkeypatch.setenv("LFO_MAP_PATH", str(tmp_path))
    with pytest.raises(MapError, match=r"broken\.txt:2:4: unknown character"):
        load_map("broken")


def test_unknown_name_lists_valid_names():
    with pytest.raises(MapError) as ei:
        load_map("9x9")
    msg = str(ei.value)
    assert "9x9" in msg and all(n in msg for n in PAPER_MAPS)
    with pytest.raises(MapError, match="no such map file"):
        load_map("nowhere/9x9.txt")
