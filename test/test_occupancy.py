"""Occupancy grids (core.world.occupancy) against an independent brute-force reference: the exact
distance from each point to every occupied square, computed cell by cell."""
from __future__ import annotations

import importlib.util
import math
from pathlib import Path

import numpy as np
import pytest

from density_planner_ros.core.model.config import ConfigError
from density_planner_ros.core.world.occupancy import (OccupancyMap, load_map_yaml,
                                                occupancy_from_message_fields,
                                                occupancy_from_values, write_map_yaml)

ROOT = Path(__file__).resolve().parents[1]


def brute_distance(occupied, resolution, origin, points, outside_occupied):
    """Exact distance from each (x, y) point to the union of the closed occupied squares
    (and to the plane outside the grid's open rectangle when that counts)."""
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    ox, oy, yaw = origin
    dx, dy = pts[:, 0] - ox, pts[:, 1] - oy
    gx = math.cos(yaw) * dx + math.sin(yaw) * dy          # into the grid frame
    gy = -math.sin(yaw) * dx + math.cos(yaw) * dy
    best = np.full(len(pts), np.inf)
    for row, col in np.argwhere(occupied):
        x0, x1 = col * resolution, (col + 1) * resolution
        y0, y1 = row * resolution, (row + 1) * resolution
        ex = np.maximum(np.maximum(x0 - gx, gx - x1), 0.0)
        ey = np.maximum(np.maximum(y0 - gy, gy - y1), 0.0)
        best = np.minimum(best, np.sqrt(ex * ex + ey * ey))
    if outside_occupied:
        h, w = occupied.shape
        width, height = w * resolution, h * resolution
        inside = (gx > 0) & (gx < width) & (gy > 0) & (gy < height)
        to_border = np.minimum(np.minimum(gx, width - gx), np.minimum(gy, height - gy))
        best = np.minimum(best, np.where(inside, to_border, 0.0))
    return best.reshape(np.shape(points)[:-1])


def random_grid(rng, resolution, yaw, outside_occupied):
    h, w = rng.integers(1, 9, size=2)
    occupied = rng.random((h, w)) < rng.uniform(0.0, 0.5)
    origin = (rng.integers(-8, 9) * 0.125, rng.integers(-8, 9) * 0.125, yaw)
    return OccupancyMap(occupied, resolution, origin, outside_occupied=outside_occupied)


def one_line(exc_info) -> str:
    text = str(exc_info.value)
    assert "\n" not in text and text
    return text


# ---------------------------------------------------------------------- the predicate
@pytest.mark.parametrize("outside_occupied", [True, False])
@pytest.mark.parametrize("seed", range(6))
def test_collides_is_exact_on_dyadic_grids_including_cell_edges(seed, outside_occupied):
    # resolution, origin, points and radii on a 1/8-cell lattice: every distance and
    # comparison is exact, so the predicate must agree everywhere (edges and corners
    # shared by free and occupied cells, discs just touching a cell, radius 0)
    rng = np.random.default_rng(seed)
    for resolution in (0.125, 0.25, 0.5, 1.0):
        m = random_grid(rng, resolution, 0.0, outside_occupied)
        h, w = m.occupied.shape
        n = 4000
        lattice = np.stack([rng.integers(-24, 8 * w + 24, n), rng.integers(-24, 8 * h + 24, n)],
                           axis=1) / 8.0
        on_edges = np.floor(lattice[:1000])                 # cell corners
        lattice[:1000] = on_edges
        lattice[1000:2000, 0] = np.floor(lattice[1000:2000, 0])   # on vertical edges
        pts = np.array(m.origin[:2]) + lattice * resolution
        radius = rng.integers(0, 25, n) / 8.0 * resolution
        radius[:500] = 0.0
        d = brute_distance(m.occupied, resolution, m.origin, pts, outside_occupied)
        np.testing.assert_array_equal(m.collides(pts, radius), d <= radius)


@pytest.mark.parametrize("outside_occupied", [True, False])
@pytest.mark.parametrize("seed", range(6))
def test_collides_never_misses_a_touch_with_a_rotated_origin(seed, outside_occupied):
    rng = np.random.default_rng(100 + seed)
    for resolution in (0.05, 0.37, 1.3):
        m = random_grid(rng, resolution, rng.uniform(-math.pi, math.pi), outside_occupied)
        h, w = m.occupied.shape
        cells = np.stack([rng.uniform(-2, w + 2, 5000), rng.uniform(-2, h + 2, 5000)], axis=1)
        pts = m.to_world(cells)
        radius = rng.uniform(0.0, 3.0 * resolution, 5000)
        radius[:1000] = 0.0
        d = brute_distance(m.occupied, resolution, m.origin, pts, outside_occupied)
        got = m.collides(pts, radius)
        assert got[d <= radius].all()                        # never a false free
        assert not got[d > radius + 1e-7].any()              # and exact beyond rounding


@pytest.mark.parametrize("seed", range(4))
def test_the_lattice_table_holds_the_exact_distances_to_the_occupied_cells(seed):
    # every point of the half-cell lattice (corners, edge midpoints, centres): the table's
    # distance is the brute-force distance to the closed occupied squares
    rng = np.random.default_rng(300 + seed)
    m = random_grid(rng, 0.25, 0.0, False)
    if not m.occupied.any():
        m = OccupancyMap(np.ones((2, 3), dtype=bool), 0.25, m.origin, outside_occupied=False)
    h, w = m.occupied.shape
    b, a = np.mgrid[0:2 * h + 1, 0:2 * w + 1]
    pts = m.to_world(np.stack([a / 2.0, b / 2.0], axis=-1))
    want = brute_distance(m.occupied, m.resolution, m.origin, pts, False) / m.resolution
    np.testing.assert_allclose(m._lattice_distance, want, rtol=0, atol=1e-6)


@pytest.mark.parametrize("outside_occupied", [True, False])
def test_collides_is_the_same_with_and_without_the_lattice_table(monkeypatch, outside_occupied):
    # the lattice's tighter bounds only decide sooner what the window test decides: the
    # same answers, position by position, as the cell-centre bounds alone (a grid too
    # large for the table) and as the brute force, radii in the band of a cell's width
    rng = np.random.default_rng(17)
    occupied = rng.random((40, 60)) < 0.05
    with_table = OccupancyMap(occupied, 0.05, (0.3, -0.2, 0.4), outside_occupied=outside_occupied)
    assert with_table._lattice_distance is not None       # built (and kept) before the patch
    monkeypatch.setattr("density_planner_ros.core.world.occupancy.MAX_LATTICE_POINTS", 0)
    without = OccupancyMap(occupied, 0.05, (0.3, -0.2, 0.4), outside_occupied=outside_occupied)
    assert without._lattice_distance is None
    cells = np.stack([rng.uniform(-3, 63, 20000), rng.uniform(-3, 43, 20000)], axis=1)
    pts = with_table.to_world(cells)
    d = brute_distance(occupied, 0.05, with_table.origin, pts, outside_occupied)
    for radius in (0.0, 0.07, 0.15, rng.uniform(0.0, 0.3, 20000)):
        got = with_table.collides(pts, radius)
        np.testing.assert_array_equal(got, without.collides(pts, radius))
        assert got[d <= radius].all() and not got[d > np.asarray(radius) + 1e-7].any()
    at = with_table.locate(pts)               # several radii on one located set
    np.testing.assert_array_equal(with_table.collides(pts, 0.15, located=at),
                                  without.collides(pts, 0.15))


def test_a_shared_edge_counts_as_occupied():
    occupied = np.array([[False, True], [False, False]])    # cell (row 0, column 1)
    m = OccupancyMap(occupied, 1.0, (0.0, 0.0, 0.0), outside_occupied=False)
    pts = np.array([[1.0, 0.5],    # on the edge between (0, 0) free and (0, 1) occupied
                    [1.0, 1.0],    # the corner it shares with (1, 0) and (1, 1)
                    [0.5, 0.5],    # inside the free cell (0, 0)
                    [0.999, 0.5],  # just left of the edge
                    [1.5, 0.5],    # inside the occupied cell
                    [2.0, 0.0]])   # its lower-right corner, on the grid's border
    np.testing.assert_array_equal(m.collides(pts, 0.0), [True, True, False, False, True, True])
    # a disc exactly reaching the edge touches it
    assert m.collides([0.5, 0.5], 0.5) and not m.collides([0.5, 0.5], 0.49)
    # outside the grid: free here, occupied by default
    assert not m.collides([-0.5, 0.5], 0.0)
    assert OccupancyMap(occupied, 1.0, (0.0, 0.0, 0.0)).collides([0.5, 0.5], 0.5)
    assert not OccupancyMap(occupied, 1.0, (0.0, 0.0, 0.0)).collides([0.5, 0.6], 0.49)


def test_shapes_radius_arrays_float32_and_non_finite_positions():
    rng = np.random.default_rng(7)
    m = OccupancyMap(rng.random((20, 30)) < 0.1, 0.1, (-1.0, 0.5, 0.4))
    pts = m.to_world(np.stack([rng.uniform(-3, 33, (4, 50)), rng.uniform(-3, 23, (4, 50))],
                              axis=-1))
    radius = rng.uniform(0, 0.3, (4, 1))                     # one per row, broadcast
    got = m.collides(pts, radius)
    assert got.shape == (4, 50) and got.dtype == bool
    for row in range(4):                                     # the same as per row
        np.testing.assert_array_equal(got[row], m.collides(pts[row], float(radius[row, 0])))
    p32 = pts.astype(np.float32)
    np.testing.assert_array_equal(m.collides(p32, radius), m.collides(p32.astype(float), radius))
    assert m.collides(pts[0, 0], 0.1).shape == ()
    bad = np.array([[np.nan, 0.0], [0.0, np.inf], [-np.inf, 1.0], [1e308, 1e308]])
    free = OccupancyMap(np.zeros((3, 3), bool), 1.0, (0.0, 0.0, 0.0), outside_occupied=False)
    assert free.collides(bad, 0.0)[:3].all()
    np.testing.assert_array_equal(free.distance_lower_bound(bad)[:3], 0.0)
    with pytest.raises(ConfigError):
        m.collides(pts, -0.1)
    with pytest.raises(ConfigError):
        m.collides(pts, np.zeros(3))
    with pytest.raises(ConfigError):
        m.collides(np.zeros((4, 3)), 0.0)


# ---------------------------------------------------------------------- bounds
@pytest.mark.parametrize("outside_occupied", [True, False])
def test_distance_lower_bound_is_a_lower_bound_and_a_safe_prefilter(outside_occupied):
    rng = np.random.default_rng(11)
    for trial in range(20):
        resolution = rng.uniform(0.03, 1.0)
        m = random_grid(rng, resolution, rng.uniform(-3, 3) if trial % 2 else 0.0,
                        outside_occupied)
        h, w = m.occupied.shape
        cells = np.stack([rng.uniform(-4, w + 4, 3000), rng.uniform(-4, h + 4, 3000)], axis=1)
        pts = m.to_world(cells)
        d = brute_distance(m.occupied, resolution, m.origin, pts, outside_occupied)
        lb = m.distance_lower_bound(pts)
        assert (lb <= d).all()
        inside = ((cells >= 0) & (cells <= [w, h])).all(axis=1)   # and not vacuous there
        assert (lb[inside] >= d[inside] - 2 * math.sqrt(2) * resolution).all()
        r = rng.uniform(0, 2 * resolution, 3000)
        assert not m.collides(pts, r)[lb > r].any()


def test_clearance_is_within_about_a_cell():
    rng = np.random.default_rng(12)
    m = OccupancyMap(rng.random((30, 40)) < 0.05, 0.05, (0.3, -0.2, 0.7), outside_occupied=False)
    pts = m.to_world(np.stack([rng.uniform(0, 40, 4000), rng.uniform(0, 30, 4000)], axis=1))
    d = brute_distance(m.occupied, m.resolution, m.origin, pts, False)
    c = m.clearance(pts)
    assert np.abs(c - d).max() <= 1.5 * m.resolution
    assert (c[d == 0] == 0).all()


def test_grid_without_occupied_cells():
    m = OccupancyMap(np.zeros((5, 5), bool), 0.5, (0.0, 0.0, 0.0), outside_occupied=False)
    pts = np.array([[1.0, 1.0], [-3.0, 1.0]])
    assert not m.collides(pts, 100.0).any()
    assert np.isinf(m.distance_lower_bound(pts)).all()
    inside = OccupancyMap(np.zeros((5, 5), bool), 0.5, (0.0, 0.0, 0.0))   # outside occupied
    np.testing.assert_array_equal(inside.collides(pts, [0.4, 0.0]), [False, True])
    np.testing.assert_allclose(inside.distance_lower_bound(pts), [1.0, 0.0], atol=1e-8)


# ---------------------------------------------------------------------- values, messages
def test_values_thresholds_and_unknown_cells():
    values = np.array([[-1, 0, 1, 50], [98, 99, 100, 0]])
    m = occupancy_from_values(values, 0.1, (0.0, 0.0, 0.0))
    np.testing.assert_array_equal(m.occupied, [[1, 0, 0, 0], [0, 1, 1, 0]])
    assert m.outside_occupied
    free = occupancy_from_values(values, 0.1, (0.0, 0.0, 0.0), occupied_threshold=50,
                                 unknown="free")
    np.testing.assert_array_equal(free.occupied, [[0, 0, 0, 1], [1, 1, 1, 0]])
    assert not free.outside_occupied                          # follows unknown ...
    assert occupancy_from_values(values, 0.1, (0, 0, 0), unknown="free",
                                 outside_occupied=True).outside_occupied   # ... unless told


def test_message_fields_are_row_major_from_the_origin_corner():
    # 3 wide, 2 high; data[width * row + column]; only cell (row 1, column 2) occupied
    data = [0, 0, 0, 0, 0, 100]
    m = occupancy_from_message_fields(3, 2, 0.5, (10.0, 20.0, 0.0), data, "odom")
    assert m.frame_id == "odom" and m.occupied.shape == (2, 3)
    assert m.occupied[1, 2] and m.occupied.sum() == 1
    centre = (10.0 + 2.5 * 0.5, 20.0 + 1.5 * 0.5)
    assert m.collides(centre, 0.0) and not m.collides((10.25, 20.25), 0.0)
    # yaw pi/2: the grid's x axis is the frame's y axis
    rot = occupancy_from_message_fields(3, 2, 0.5, (0.0, 0.0, math.pi / 2), data, "map")
    assert rot.collides((-0.75, 1.25), 0.0) and not rot.collides((-0.25, 0.25), 0.0)
    assert rot.collides((1.25, 0.75), 0.0)                   # outside: unknown = occupied
    summary = m.summary()
    assert summary["width"] == 3 and summary["height"] == 2 and summary["occupied_cells"] == 1


@pytest.mark.parametrize("call, expected", [
    (lambda: occupancy_from_message_fields(3, 2, 0.5, (0, 0, 0), [0] * 5, "map"),
     "grid data has 5 cells, width x height = 3 x 2 = 6"),
    (lambda: occupancy_from_message_fields(3, 2, 0.0, (0, 0, 0), [0] * 6, "map"),
     "resolution"),
    (lambda: occupancy_from_message_fields(3, 2, -0.1, (0, 0, 0), [0] * 6, "map"),
     "resolution"),
    (lambda: occupancy_from_message_fields(3, 2, math.nan, (0, 0, 0), [0] * 6, "map"),
     "resolution"),
    (lambda: occupancy_from_message_fields(0, 2, 0.5, (0, 0, 0), [], "map"), "width"),
    (lambda: occupancy_from_message_fields(3, 2, 0.5, (0, math.inf, 0), [0] * 6, "map"),
     "origin"),
    (lambda: occupancy_from_values([[0, 101]], 0.1, (0, 0, 0)),
     "grid value 101 at row 0, column 1 is outside -1..100"),
    (lambda: occupancy_from_values([[-2, 0]], 0.1, (0, 0, 0)), "outside -1..100"),
    (lambda: occupancy_from_values([[0.5, 0]], 0.1, (0, 0, 0)), "integer"),
    (lambda: occupancy_from_values([[0, 0]], 0.1, (0, 0, 0), unknown="maybe"), "unknown"),
    (lambda: occupancy_from_values([[0, 0]], 0.1, (0, 0, 0), occupied_threshold=0),
     "occupied_threshold"),
    (lambda: occupancy_from_values([[0, 0]], 0.1, (0, 0, 0), occupied_threshold=True),
     "occupied_threshold"),
    (lambda: OccupancyMap(np.zeros((2, 2), int), 0.1, (0, 0, 0)), "boolean"),
    (lambda: OccupancyMap(np.zeros((0, 2), bool), 0.1, (0, 0, 0)), "each side"),
    (lambda: OccupancyMap(np.zeros((2, 5000), bool), 0.1, (0, 0, 0)), "each side"),
    (lambda: OccupancyMap(np.zeros((2, 2), bool), 0.0, (0, 0, 0)), "resolution"),
    (lambda: OccupancyMap(np.zeros((2, 2), bool), 101.0, (0, 0, 0)), "resolution"),
    (lambda: OccupancyMap(np.zeros((2, 2), bool), 0.1, (0, 0)), "origin"),
])
def test_bad_grids_are_refused_with_one_line(call, expected):
    with pytest.raises(ConfigError) as exc:
        call()
    assert expected in one_line(exc)


# ---------------------------------------------------------------------- map_server files
def write_map(tmp_path, pixels: bytes, **keys) -> Path:
    (tmp_path / "tiny.pgm").write_bytes(pixels)
    doc = {"image": "tiny.pgm", "resolution": 0.5, "origin": [1.0, 2.0, 0.0],
           "occupied_thresh": 0.65, "free_thresh": 0.25, "negate": 0} | keys
    text = "".join(f"{k}: {v}\n" for k, v in doc.items())
    (tmp_path / "tiny.yaml").write_text(text)
    return tmp_path / "tiny.yaml"


#: 3 x 2 pixels, top row first. With negate 0, p = (255 - x) / 255:
#: 0 -> 1.0 occupied; 89 -> 0.651 occupied; 90 -> 0.647 unknown;
#: 191 -> 0.251 unknown; 192 -> 0.247 free; 255 -> 0.0 free
TINY = b"P5\n# a comment\n3 2\n# another\n255\n" + bytes([0, 89, 90, 191, 192, 255])


def test_load_map_yaml_trinary_with_the_row_flip(tmp_path):
    m = load_map_yaml(write_map(tmp_path, TINY))
    # image top row (0, 89, 90) is the highest y: grid row 1
    np.testing.assert_array_equal(m.occupied, [[True, False, False], [True, True, True]])
    assert m.resolution == 0.5 and m.origin == (1.0, 2.0, 0.0) and m.frame_id == "map"
    assert m.collides((1.25, 2.25), 0.0) and not m.collides((1.75, 2.25), 0.0)
    free = load_map_yaml(write_map(tmp_path, TINY), unknown="free", frame_id="world")
    np.testing.assert_array_equal(free.occupied, [[False, False, False], [True, True, False]])
    assert free.frame_id == "world" and not free.outside_occupied


def test_load_map_yaml_negate_scale_raw_and_plain_pgm(tmp_path):
    # negate: p = x / 255: 0.0 free, 0.349 and 0.353 unknown, 0.749, 0.753, 1.0 occupied
    neg = load_map_yaml(write_map(tmp_path, TINY, negate=1), unknown="free")
    np.testing.assert_array_equal(neg.occupied, [[True, True, True], [False, False, False]])
    # scale: in between rint(100 (p - 0.25) / 0.4): 90 -> 99 (0.647), 191 -> 0 (0.251)
    scale = load_map_yaml(write_map(tmp_path, TINY, mode="scale"), unknown="free")
    np.testing.assert_array_equal(scale.occupied, [[False, False, False], [True, True, True]])
    scale_100 = load_map_yaml(write_map(tmp_path, TINY, mode="scale"), occupied_threshold=100)
    np.testing.assert_array_equal(scale_100.occupied, [[False, False, False], [True, True, False]])
    # raw: the pixel value itself when <= 100 (0, 89, 90), else unknown (-1)
    raw = load_map_yaml(write_map(tmp_path, TINY, mode="raw"), occupied_threshold=90)
    np.testing.assert_array_equal(raw.occupied, [[True, True, True], [False, False, True]])
    plain = b"P2\n3 2\n# values\n255\n0 89 90\n191 192 255\n"
    np.testing.assert_array_equal(load_map_yaml(write_map(tmp_path, plain)).occupied,
                                  load_map_yaml(write_map(tmp_path, TINY)).occupied)
    small_maxval = b"P5 3 2 15\n" + bytes([0, 5, 6, 11, 12, 15])   # 15 = white
    np.testing.assert_array_equal(load_map_yaml(write_map(tmp_path, small_maxval)).occupied,
                                  [[True, False, False], [True, True, True]])


def test_write_map_yaml_round_trips(tmp_path):
    rng = np.random.default_rng(3)
    for yaw, outside in ((0.0, True), (0.3, False)):
        m = OccupancyMap(rng.random((17, 23)) < 0.3, 0.05, (-1.5, 2.25, yaw),
                         outside_occupied=outside)
        write_map_yaml(m, tmp_path / "m.yaml", "m.pgm")
        back = load_map_yaml(tmp_path / "m.yaml", unknown="occupied" if outside else "free")
        np.testing.assert_array_equal(back.occupied, m.occupied)
        assert (back.resolution, back.origin, back.outside_occupied) == (
            m.resolution, m.origin, m.outside_occupied)
        assert (tmp_path / "m.pgm").read_bytes().startswith(b"P5")


@pytest.mark.parametrize("image, keys, expected", [
    (TINY, {"image": "missing.pgm"}, "does not exist"),
    (b"P6\n3 2\n255\n" + bytes(18), {}, "no PGM (P5 or P2) header"),
    (b"\x89PNG\r\n\x1a\n" + bytes(30), {}, "a PNG image"),
    (b"P5\n3 x\n255\n" + bytes(6), {}, "no PGM (P5 or P2) header"),
    (b"P5\n3 2\n255\n" + bytes(5), {}, "5 bytes of pixels, 3 x 2 needs 6"),
    (b"P5\n3 2\n65535\n" + bytes(12), {}, "maxval 65535"),
    (b"P5\n3 2\n15\n" + bytes([0, 0, 0, 0, 0, 16]), {}, "above its maxval"),
    (b"P2\n3 2\n255\n0 0 0 0 0\n", {}, "6 decimal pixel values"),
    (TINY, {"mode": "fancy"}, "mode must be one of"),
    (TINY, {"negate": 2}, "negate must be 0 or 1"),
    (TINY, {"free_thresh": 0.7}, "must be below occupied_thresh"),
    (TINY, {"resolution": 0}, "resolution"),
    (TINY, {"origin": [0, 0]}, "origin"),
    (TINY, {"occupied_thresh": 1.5}, "occupied_thresh"),
])
def test_bad_map_files_are_refused_with_one_line(tmp_path, image, keys, expected):
    with pytest.raises(ConfigError) as exc:
        load_map_yaml(write_map(tmp_path, image, **keys))
    assert expected in one_line(exc)


def test_a_map_image_outside_its_folder_that_is_no_image_is_refused_without_its_content(
        tmp_path):
    """The error names the path and the reason, never the bytes of a file that is not a
    map image (here a password-file look-alike the YAML points to outside its folder)."""
    secret = tmp_path / "etc" / "passwd"
    secret.parent.mkdir()
    secret.write_text("admin:x:0:0:admin:/home/admin:/bin/zsh\ndaemon:x:1:1::/usr/sbin\n")
    maps = tmp_path / "maps"
    maps.mkdir()
    yaml_path = write_map(maps, TINY, image="../etc/passwd")
    with pytest.raises(ConfigError) as exc:
        load_map_yaml(yaml_path)
    line = one_line(exc)
    assert "no PGM (P5 or P2) header" in line and "passwd" in line, line
    for piece in ("admin", ":x:", "zsh", "daemon"):
        assert piece not in line, line


def test_missing_map_file_and_key(tmp_path):
    with pytest.raises(ConfigError) as exc:
        load_map_yaml(tmp_path / "nowhere.yaml")
    assert "does not exist" in one_line(exc)
    (tmp_path / "nokey.yaml").write_text("image: a.pgm\nresolution: 0.1\n")
    with pytest.raises(ConfigError) as exc:
        load_map_yaml(tmp_path / "nokey.yaml")
    assert "missing 'origin'" in one_line(exc)


def test_shipped_office_map_matches_its_generator():
    spec = importlib.util.spec_from_file_location("make_office_map",
                                                  ROOT / "tools" / "make_office_map.py")
    tool = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(tool)
    expected = tool.office_map()
    shipped = load_map_yaml(ROOT / "config" / "maps" / "office.yaml")
    np.testing.assert_array_equal(shipped.occupied, expected.occupied)
    assert shipped.occupied.shape == (400, 400)
    assert (shipped.resolution, shipped.origin) == (0.05, (-1.0, -1.0, 0.0))
    # a doorway (lower corridor wall, x 1.0..2.0) is open, the wall beside it is not
    assert not shipped.collides((1.5, 7.925), 0.45)
    assert shipped.collides((0.5, 7.925), 0.0) and shipped.collides((2.5, 7.925), 0.0)
