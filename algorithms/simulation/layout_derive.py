"""What the real-data layout sources (``layout_osm.py``, ``layout_gpkg.py``)
share: the world window (the UTM zone of the layout's centre, the extent, the
memory check), reprojection into it, and the step that turns what a source
read (``SourceFeatures``: centrelines, mapped surfaces, points) into a
``Layout``: roads buffered by their width, sidewalks derived along roads where
none are mapped, crosswalks across roads, seeded building heights and tree
sizes, landmark sites, and the walkable lines the route planner joins into a
graph (``route.py``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from pyproj import CRS, Transformer
from shapely.geometry import LineString, Point, box
from shapely.ops import transform, unary_union

from ..classes import BURN_ORDER, REFERENCE_CLASSES
from ..geo import utm_epsg
from ..progress import SILENT, UserError
from .landmarks import LANDMARK_COLOURS, LANDMARK_KINDS
from .layout import OTHER_SURFACE, LandmarkSite, Layout, LayoutFeature
from .shapes import clean, polygon_parts
from .world_model import Tree

DEFAULT_WINDOW_M = 600.0          # the default extent when the layout is larger, metres square
# Peak memory of a world build + render is about this many bytes per cell
# (rasters, the albedo, the rasteriser's index, the renderers' buffers): a
# 600 m window at 0.25 m cells (5.8 M cells) peaks near 1.4 GB.
BYTES_PER_CELL = 240
MEMORY_BUDGET_BYTES = 6 * 1024 ** 3
SIDEWALK_WIDTH = 2.5              # a derived or mapped sidewalk without a width, metres
PATH_WIDTH = 2.0                  # footways and paths without a width
CROSSWALK_WIDTH = 3.0             # along the road
# A crossing line reaches past the sidewalk centrelines (at SIDEWALK_WIDTH / 2
# beyond the curb), so the route graph is noded where they meet.
CROSSING_REACH = 0.8 * SIDEWALK_WIDTH
DEFAULT_ROAD_WIDTH = 6.0
BUILDING_HEIGHT = (9.0, 24.0)     # seeded where the data has no height
LEVEL_HEIGHT = 3.0                # metres per building:levels
CROWN_RADIUS = (2.0, 4.0)
CROWN_BOTTOM = (2.0, 3.5)
CROWN_TOP = (6.0, 12.0)
MAX_LANDMARKS = 24
LANDMARK_CLEARANCE = 4.0          # a landmark site this far from walkable lines and buildings, metres
ROUTE_MARGIN = 4.0                # the route stays this far inside the extent
TREE_ROW_SPACING = 8.0
# Roads over vegetation, sidewalks over roads (a mapped sidewalk overlapping a
# buffered centreline keeps its cells), crosswalks over sidewalks, buildings last.
ON_TOP = ("sidewalk", "crosswalk", "building")
REAL_BURN_ORDER = (OTHER_SURFACE,) + tuple(c for c in BURN_ORDER if c not in ON_TOP) + ON_TOP
ROOF_MATERIALS = ("bitumen", "grey_membrane", "gravel", "light_membrane", "dark_metal")
FLAT = 2                          # shapely's flat line end (CAP_STYLE.flat)
FACADES = ("cream", "yellow", "white", "pink", "light_blue", "grey", "ochre", "brick")


@dataclass
class Window:
    """The part of a layout to build, in the world CRS (UTM, whole metres)."""
    epsg: int
    bounds: tuple          # (xmin, ymin, xmax, ymax)

    @property
    def box(self):
        return box(*self.bounds)


@dataclass
class SourceFeatures:
    """What a layout source read, in the world CRS. Lines carry (geometry,
    width or None, attributes); surfaces (geometry, attributes)."""
    roads: list = field(default_factory=list)            # centrelines; attrs "sidewalk": both/left/right/no
    sidewalk_areas: list = field(default_factory=list)
    sidewalk_lines: list = field(default_factory=list)
    paths: list = field(default_factory=list)            # footways, paths, pedestrian streets
    paved_areas: list = field(default_factory=list)      # pedestrian squares
    crossing_lines: list = field(default_factory=list)   # (line, attrs)
    crossing_points: list = field(default_factory=list)  # (x, y)
    crosswalk_areas: list = field(default_factory=list)
    other_areas: list = field(default_factory=list)      # painted, not published (cycle tracks, parking)
    buildings: list = field(default_factory=list)        # (polygon, height or None, attrs)
    green: list = field(default_factory=list)
    trees: list = field(default_factory=list)            # (x, y, crown radius or None)
    tree_rows: list = field(default_factory=list)        # lines
    landmarks: list = field(default_factory=list)        # (kind, x, y, name or None)
    derive_sidewalks: bool = False      # along every road on both sides (no sidewalks in the data)
    derive_crosswalks: bool = False     # across every junction's legs (no crosswalks in the data)


# ------------------------------------------------------------------ window
def to_world(epsg_from, epsg_to):
    """A function reprojecting shapely geometries (x/y axis order)."""
    tr = Transformer.from_crs(CRS.from_user_input(epsg_from), CRS.from_epsg(epsg_to), always_xy=True)

    def project(geom):
        return transform(lambda x, y, z=None: tr.transform(x, y), geom)
    return project


def plan_window(*, layout_bounds, layout_crs, extent=None, cell=0.25, progress=SILENT, name="layout"):
    """The world window: the UTM zone of the layout's centre; the EXTENT
    (xmin, ymin, xmax, ymax, crs) when given, else the layout's bounds, or
    DEFAULT_WINDOW_M square around its centre when larger. Refuses an extent
    that misses the layout or needs more memory than MEMORY_BUDGET_BYTES."""
    to_lonlat = Transformer.from_crs(CRS.from_user_input(layout_crs), CRS.from_epsg(4326), always_xy=True)
    lon0, lat0, lon1, lat1 = to_lonlat.transform_bounds(*layout_bounds, densify_pts=21)
    epsg = utm_epsg(lat=(lat0 + lat1) / 2, lon=(lon0 + lon1) / 2)
    to_utm = Transformer.from_crs(CRS.from_user_input(layout_crs), CRS.from_epsg(epsg), always_xy=True)
    full = to_utm.transform_bounds(*layout_bounds, densify_pts=21)
    if extent is not None:
        xmin, ymin, xmax, ymax, extent_crs = extent
        if not (xmax > xmin and ymax > ymin):
            raise UserError(f"EXTENT {extent[:4]} is empty: give an extent with a width and a height.")
        wanted = Transformer.from_crs(CRS.from_user_input(extent_crs), CRS.from_epsg(epsg),
                                      always_xy=True).transform_bounds(xmin, ymin, xmax, ymax, densify_pts=21)
        bounds = (max(wanted[0], full[0]), max(wanted[1], full[1]),
                  min(wanted[2], full[2]), min(wanted[3], full[3]))
        if bounds[2] - bounds[0] < 20.0 or bounds[3] - bounds[1] < 20.0:
            raise UserError(f"EXTENT misses the {name}: it overlaps the layout's bounds by less than "
                            f"20 x 20 m. Pick an extent inside {name} (its bounds in EPSG:4326: "
                            f"{lon0:.5f}, {lat0:.5f}, {lon1:.5f}, {lat1:.5f}).")
    else:
        cx, cy = (full[0] + full[2]) / 2, (full[1] + full[3]) / 2
        hw = min(full[2] - full[0], DEFAULT_WINDOW_M) / 2
        hh = min(full[3] - full[1], DEFAULT_WINDOW_M) / 2
        bounds = (cx - hw, cy - hh, cx + hw, cy + hh)
        if hw * 2 < full[2] - full[0] or hh * 2 < full[3] - full[1]:
            progress.log(f"The {name} covers {full[2] - full[0]:.0f} x {full[3] - full[1]:.0f} m: building "
                         f"the {2 * hw:.0f} x {2 * hh:.0f} m around its centre (set EXTENT for another part).")
    # Whole metres: every coordinate of the grid is a multiple of the cell.
    bounds = (math.floor(bounds[0]), math.floor(bounds[1]), math.ceil(bounds[2]), math.ceil(bounds[3]))
    cells = (bounds[2] - bounds[0]) * (bounds[3] - bounds[1]) / (cell * cell)
    if cells * BYTES_PER_CELL > MEMORY_BUDGET_BYTES:
        side = math.sqrt(MEMORY_BUDGET_BYTES / BYTES_PER_CELL) * cell
        raise UserError(f"EXTENT {bounds[2] - bounds[0]:.0f} x {bounds[3] - bounds[1]:.0f} m needs about "
                        f"{cells * BYTES_PER_CELL / 1024 ** 3:.1f} GB at {cell} m cells, more than the "
                        f"{MEMORY_BUDGET_BYTES / 1024 ** 3:.0f} GB budget: pick an extent of at most about "
                        f"{side:.0f} x {side:.0f} m.")
    return Window(epsg=epsg, bounds=tuple(float(v) for v in bounds))


def true_area(geom, crs):
    """Area in square metres of a geometry given in ``crs``, measured in the
    UTM zone of its centre (not the inflated area of a Web Mercator layer)."""
    to_lonlat = Transformer.from_crs(CRS.from_user_input(crs), CRS.from_epsg(4326), always_xy=True)
    c = geom.centroid
    lon, lat = to_lonlat.transform(c.x, c.y)
    return to_world(crs, utm_epsg(lat=lat, lon=lon))(geom).area


# ------------------------------------------------------------------ assemble
def assemble(source: SourceFeatures, *, window: Window, seed: int, progress=SILENT) -> Layout:
    """The Layout of ``source`` within ``window``; seeded where data is absent."""
    rng = np.random.default_rng([int(seed), 12])
    frame = window.box
    roads = [(ln, float(w or DEFAULT_ROAD_WIDTH), a) for ln, w, a in source.roads]
    carriageways = [ln.buffer(w / 2) for ln, w, _ in roads]
    carriageway = unary_union(carriageways) if carriageways else Point(0, 0).buffer(0)
    buildings = [(p, h, a) for p, h, a in source.buildings if p.intersects(frame)]
    built = unary_union([p for p, _, _ in buildings]) if buildings else None
    walk_lines = []            # walkable centrelines: the route graph's edges
    features = {name: [] for name in REFERENCE_CLASSES_AND_OTHER}

    def add(layer, geom, **attrs):
        g = clean(geom.intersection(frame) if geom is not None else None, min_area=0.05)
        if g is not None:
            features[layer].append(LayoutFeature(geometry=g, attributes=attrs))

    for (ln, w, a), poly in zip(roads, carriageways):
        add("road", poly, kind="street", name=a.get("name"), highway=a.get("highway"), width=round(w, 2))

    # Sidewalks: mapped surfaces, mapped lines, then derived strips.
    for poly, a in source.sidewalk_areas:
        add("sidewalk", poly, kind="sidewalk", name=a.get("name"), derived=0)
        walk_lines.extend(_area_centrelines(poly))
    for ln, w, a in source.sidewalk_lines:
        add("sidewalk", ln.buffer((w or SIDEWALK_WIDTH) / 2), kind="sidewalk", name=a.get("name"), derived=0)
        walk_lines.append(ln)
    derived = 0
    for ln, w, a in roads:
        sides = "both" if source.derive_sidewalks else a.get("sidewalk", "no")
        if sides not in ("both", "left", "right"):
            continue
        strip, centres = _sidewalk_strip(ln, w, sides)
        strip = strip.difference(carriageway)
        if built is not None:
            strip = strip.difference(built)
        add("sidewalk", strip, kind="sidewalk", name=a.get("name"), derived=1)
        walk_lines.extend(c.difference(carriageway) for c in centres)   # buildings: below
        derived += 1
    if derived:
        progress.log(f"Derived sidewalks ({SIDEWALK_WIDTH} m) along {derived} of {len(roads)} roads.")

    # Footways, paths and squares: walkable paved surfaces (sidewalk class, kind path/plaza).
    for ln, w, a in source.paths:
        add("sidewalk", ln.buffer((w or PATH_WIDTH) / 2), kind="path", name=a.get("name"), derived=0)
        walk_lines.append(ln)
    for poly, a in source.paved_areas:
        add("sidewalk", poly, kind="plaza", name=a.get("name"), derived=0)
        walk_lines.extend(_area_centrelines(poly))

    # Crosswalks: the part over the carriageway is painted crosswalk, the rest walkable path.
    crossings = [ln for ln, _ in source.crossing_lines]
    crossings += _point_crossings(source.crossing_points, roads, near=crossings)
    if source.derive_crosswalks:
        made = _junction_crossings(roads)
        crossings += made
        progress.log(f"Derived {len(made)} crosswalks across the legs of the road junctions.")
    for poly, _ in source.crosswalk_areas:
        add("crosswalk", poly, kind="crosswalk")
        walk_lines.extend(_area_centrelines(poly))
    for ln in crossings:
        band = ln.buffer(CROSSWALK_WIDTH / 2, cap_style=FLAT)
        add("crosswalk", band.intersection(carriageway), kind="crosswalk")
        add("sidewalk", band.difference(carriageway).intersection(ln.buffer(PATH_WIDTH / 2, cap_style=FLAT)),
            kind="path", name=None, derived=1)
        walk_lines.append(ln)

    for poly, a in source.other_areas:
        add(OTHER_SURFACE, poly, kind=a.get("kind", "paved"))
    for poly, a in source.green:
        add("vegetation", poly, kind=a.get("kind", "green"))

    seeded = 0
    for poly, height, a in buildings:
        if height is None or not np.isfinite(height) or height <= 0:
            height = float(rng.uniform(*BUILDING_HEIGHT))
            seeded += 1
        add("building", poly, height=round(float(height), 2), roof="flat", ridge="",
            material=str(rng.choice(ROOF_MATERIALS)), facade=str(rng.choice(FACADES)),
            name=a.get("name"), source_id=a.get("source_id"))
    if seeded:
        progress.log(f"Seeded heights ({BUILDING_HEIGHT[0]:.0f}-{BUILDING_HEIGHT[1]:.0f} m) for {seeded} of "
                     f"{len(buildings)} buildings without a height.")

    trees = _trees(source, frame, built, rng, progress)
    # The route graph's edges stay inside the extent and out of buildings
    # (passages through them are not rendered).
    inner = box(*frame.buffer(-ROUTE_MARGIN).bounds)
    walk = [g for g in (ln.intersection(inner) for ln in walk_lines) if not g.is_empty]
    if built is not None and walk:
        walk = [g for g in (ln.difference(built) for ln in walk) if not g.is_empty]
    sites = _landmark_sites(source.landmarks, frame=frame, walk=walk, built=built, carriageway=carriageway)
    progress.log(f"Layout: {sum(len(v) for v in features.values())} surfaces, {len(trees)} trees, "
                 f"{len(sites)} landmark sites, {len(walk)} walkable lines.")
    return Layout(crs_epsg=window.epsg, extent=window.bounds, features=features, trees=trees,
                  landmarks=sites, walkways=walk, burn_order=REAL_BURN_ORDER)


REFERENCE_CLASSES_AND_OTHER = (OTHER_SURFACE,) + tuple(REFERENCE_CLASSES)


def _sidewalk_strip(line, width, sides):
    """The sidewalk strip(s) along a centreline and their centrelines."""
    outer, inner = width / 2 + SIDEWALK_WIDTH, width / 2
    strip = line.buffer(outer, cap_style=FLAT).difference(line.buffer(inner, cap_style=FLAT))
    offset = width / 2 + SIDEWALK_WIDTH / 2
    centres = []
    if sides in ("both", "left"):
        centres.append(line.parallel_offset(offset, "left"))
    if sides in ("both", "right"):
        centres.append(line.parallel_offset(offset, "right"))
    if sides != "both":
        sign = 1.0 if sides == "left" else -1.0
        strip = strip.intersection(line.buffer(sign * (outer + 1.0), single_sided=True))
    return strip, [c for c in centres if not c.is_empty]


def _area_centrelines(poly):
    """Walkable lines through a mapped surface: its rings pulled 1 m inside
    (a surface narrower than 2.5 m keeps its own outline)."""
    out = []
    for part in polygon_parts(poly):
        inner = part.buffer(-1.0)
        rings = [r for p in polygon_parts(inner) for r in [p.exterior, *p.interiors]]
        out.extend(LineString(r.coords) for r in (rings or [part.exterior]))
    return out


def _nearest_road(x, y, roads):
    best = None
    p = Point(x, y)
    for ln, w, _ in roads:
        d = ln.distance(p)
        if d <= w / 2 + 1.0 and (best is None or d < best[0]):
            best = (d, ln, w)
    return best


def _across(line, s, width, reach):
    """A line across ``line`` at distance ``s`` along it, ``reach`` metres each side."""
    s0, s1 = max(s - 0.5, 0.0), min(s + 0.5, line.length)
    a, b = line.interpolate(s0), line.interpolate(s1)
    dx, dy = b.x - a.x, b.y - a.y
    n = math.hypot(dx, dy) or 1.0
    c = line.interpolate(s)
    nx, ny = -dy / n, dx / n
    return LineString([(c.x - nx * reach, c.y - ny * reach), (c.x + nx * reach, c.y + ny * reach)])


def _point_crossings(points, roads, near):
    """Crossing nodes on a road without a mapped crossing way: a line across the road."""
    mapped = unary_union(near).buffer(2.0) if near else None
    out = []
    for x, y in points:
        if mapped is not None and mapped.contains(Point(x, y)):
            continue
        hit = _nearest_road(x, y, roads)
        if hit is None:
            continue
        _, ln, w = hit
        out.append(_across(ln, ln.project(Point(x, y)), w, w / 2 + CROSSING_REACH))
    return out


def _junction_crossings(roads):
    """A crosswalk across each leg of every junction of three or more legs,
    just outside the crossing roads' sidewalks. The centrelines are noded
    first: a junction need not be at the end of a line."""
    lines = [ln for ln, _, _ in roads]
    legs = [seg for seg in _parts(unary_union(lines)) if seg.length > 0]
    degree = {}
    for seg in legs:
        for end in (seg.coords[0], seg.coords[-1]):
            key = tuple(np.round(end, 2))
            degree[key] = degree.get(key, 0) + 1
    width = [max((w for ln, w, _ in roads if ln.distance(seg.interpolate(0.5, normalized=True)) < 0.01),
                 default=DEFAULT_ROAD_WIDTH) for seg in legs]
    widest = {}
    for seg, w in zip(legs, width):
        for end in (seg.coords[0], seg.coords[-1]):
            key = tuple(np.round(end, 2))
            widest[key] = max(widest.get(key, 0.0), w)
    out = []
    for seg, w in zip(legs, width):
        for at_start, end in ((True, seg.coords[0]), (False, seg.coords[-1])):
            key = tuple(np.round(end, 2))
            if degree[key] < 3:
                continue
            s = widest[key] / 2 + SIDEWALK_WIDTH + CROSSWALK_WIDTH / 2
            if seg.length < 2 * s + 2.0:
                continue
            out.append(_across(seg, s if at_start else seg.length - s, w, w / 2 + CROSSING_REACH))
    return out


def _parts(geom):
    if geom.geom_type == "LineString":
        return [geom]
    return [g for g in getattr(geom, "geoms", []) if g.geom_type == "LineString"]


def _trees(source, frame, built, rng, progress):
    points = list(source.trees)
    for row in source.tree_rows:
        n = max(int(row.length // TREE_ROW_SPACING), 1)
        for s in np.linspace(0.0, row.length, n + 1):
            p = row.interpolate(float(s))
            points.append((p.x, p.y, None))
    out = []
    for x, y, radius in points:
        if not frame.contains(Point(x, y)) or (built is not None and built.contains(Point(x, y))):
            continue
        r = float(radius) if radius else float(rng.uniform(*CROWN_RADIUS))
        b = float(rng.uniform(*CROWN_BOTTOM))
        t = max(float(rng.uniform(*CROWN_TOP)), b + 2.5)
        out.append(Tree(x=float(x), y=float(y), crown_radius=r, crown_bottom=b, crown_top=t))
    if any(r is None for _, _, r in points):
        progress.log("Seeded crown sizes for trees without a crown radius.")
    return out


def _landmark_sites(candidates, *, frame, walk, built, carriageway):
    """Landmark sites off the walkable lines, roads and buildings, facing the
    nearest walkable line; at most MAX_LANDMARKS, nearest the centre first."""
    if not candidates:
        return []
    blockers = [g for g in (unary_union(walk).buffer(LANDMARK_CLEARANCE) if walk else None,
                            built.buffer(LANDMARK_CLEARANCE) if built is not None else None,
                            carriageway.buffer(1.0)) if g is not None]
    blocked = unary_union(blockers)
    walk_all = unary_union(walk) if walk else None
    c = frame.centroid
    taken, sites = [], []
    for kind, x, y, name in sorted(candidates, key=lambda s: (math.hypot(s[1] - c.x, s[2] - c.y), s[0])):
        p = Point(x, y)
        if kind not in LANDMARK_KINDS or kind == "footbridge" or not frame.buffer(-10.0).contains(p):
            continue
        if blocked.contains(p) or any(p.distance(q) < 12.0 for q in taken):
            continue
        facing = (0.0, -1.0)
        if walk_all is not None:
            q = walk_all.interpolate(walk_all.project(p))
            d = math.hypot(q.x - x, q.y - y)
            if d > 0:
                facing = ((q.x - x) / d, (q.y - y) / d)
        sites.append(LandmarkSite(kind=kind, x=float(x), y=float(y), facing=facing, name=None))
        taken.append(p)
        if len(sites) == min(MAX_LANDMARKS, len(LANDMARK_COLOURS)):
            break
    return sites


def clip_line(line, frame):
    """A line's parts inside ``frame`` (LineStrings)."""
    g = line.intersection(frame)
    if g.is_empty:
        return []
    if g.geom_type == "LineString":
        return [g]
    return [p for p in getattr(g, "geoms", []) if p.geom_type == "LineString" and p.length > 0]

