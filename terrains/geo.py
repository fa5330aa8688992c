"""Where a map lies on the Earth: its projected CRS, the world position of its south-west node, its datum.

Map x, y stay local metres east and north of the map's south-west node whatever the CRS (so every
planner, file and client works unchanged); a :class:`GeoReference` maps them to the world:
``world = origin + (x, y) / metres_per_unit`` in the CRS, and through pyproj to WGS84 longitude and
latitude. The CRS is always projected (a raster in degrees is projected on import), so the grid's
axes are the CRS's grid east and grid north: in UTM they differ from true north by the meridian
convergence (about 1.8 degrees 3 degrees from the central meridian), and a map metre is a grid metre
(within 0.1 % of a metre on the ground inside a UTM zone).

Heights are above ``vertical_datum``, as the source gave them; noe never converts them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from typing import TYPE_CHECKING, Any

import numpy as np

from .errors import NoeError

if TYPE_CHECKING:  # pyproj is imported where it is used: `import terrains` stays fast
    from pyproj import CRS, Transformer

WGS84 = "EPSG:4326"
"""The CRS of every longitude and latitude noe takes or gives."""
UNKNOWN_DATUM = "unknown"
"""The vertical datum of a terrain whose source did not say."""


class GeoError(NoeError):
    """Bad geographic input: an unknown CRS, a point off the map, a map with no geo-reference."""


@lru_cache(maxsize=32)
def parse_crs(text: str) -> CRS:
    """A CRS from ``EPSG:N``, WKT or a PROJ string, its horizontal part if compound; refuses what pyproj
    does not know and geographic (degree) CRSs, which cannot hold a metric grid."""
    from pyproj import CRS
    from pyproj.exceptions import CRSError

    try:
        crs = CRS.from_user_input(text)
    except CRSError as exc:
        raise GeoError(f"unknown CRS {_short(text)!r}: {str(exc).splitlines()[0]}") from None
    if crs.is_compound:
        crs = next((c for c in crs.sub_crs_list if c.is_projected or c.is_geographic), crs)
    if not crs.is_projected:
        raise GeoError(f"CRS {crs.name!r} is not projected (its axes are in degrees): name a projected CRS "
                       "such as a UTM zone, EPSG:326NN")
    return crs


def vertical_datum_of(crs_text: str) -> str | None:
    """The vertical datum a compound CRS names, if any."""
    from pyproj import CRS
    from pyproj.exceptions import CRSError

    try:
        crs = CRS.from_user_input(crs_text)
    except CRSError:
        return None
    for sub in crs.sub_crs_list if crs.is_compound else [crs]:
        if sub.is_vertical and sub.datum is not None:
            return str(sub.datum.name)
    return None


def utm_crs(west: float, south: float, east: float, north: float) -> CRS:
    """The WGS84 UTM zone of an area given in longitude and latitude (the zone of its centre)."""
    from pyproj import CRS
    from pyproj.aoi import AreaOfInterest
    from pyproj.database import query_utm_crs_info

    lon, lat = 0.5 * (west + east), 0.5 * (south + north)
    found = query_utm_crs_info(datum_name="WGS 84", area_of_interest=AreaOfInterest(lon, lat, lon, lat))
    if not found:
        raise GeoError(f"no UTM zone covers lon {lon:.4f}, lat {lat:.4f}: name a CRS with --crs")
    return CRS.from_epsg(int(found[0].code))


@lru_cache(maxsize=64)
def _transformer(wkt: str, inverse: bool) -> Transformer:
    """Map CRS -> WGS84 (or back); pyproj keeps one native transformer per thread inside it."""
    from pyproj import Transformer

    src, dst = (WGS84, parse_crs(wkt)) if inverse else (parse_crs(wkt), WGS84)
    return Transformer.from_crs(src, dst, always_xy=True)


@dataclass(frozen=True)
class GeoReference:
    """The CRS, the world position of the south-west node and the vertical datum of a map."""

    crs_wkt: str
    """The map's projected CRS as WKT (what ``parse_crs`` accepts: EPSG:N works too)."""
    origin: tuple[float, float]
    """World coordinates (in the CRS's units) of the map's south-west node, x = y = 0."""
    vertical_datum: str = UNKNOWN_DATUM
    """What the heights are measured above (``"EGM96"``, ``"NAVD88"``, ...), or ``"unknown"``."""
    nodata_filled: int = 0
    """Nodes the source had no height for (nodata, outside its footprint after projection), filled
    from the nearest valid node."""

    def __post_init__(self) -> None:
        crs = parse_crs(self.crs_wkt)
        object.__setattr__(self, "crs_wkt", crs.to_wkt())
        try:
            ox, oy = (float(v) for v in self.origin)
        except (TypeError, ValueError):
            raise GeoError(f"GeoReference.origin must be two numbers, got {self.origin!r}") from None
        if not (math.isfinite(ox) and math.isfinite(oy)):
            raise GeoError(f"GeoReference.origin must be finite, got {self.origin!r}")
        object.__setattr__(self, "origin", (ox, oy))
        if not isinstance(self.vertical_datum, str) or not self.vertical_datum.strip():
            raise GeoError(f"GeoReference.vertical_datum must be a non-empty name, got {self.vertical_datum!r}")
        if isinstance(self.nodata_filled, bool) or not isinstance(self.nodata_filled, (int, np.integer)) \
                or self.nodata_filled < 0:
            raise GeoError(f"GeoReference.nodata_filled must be a count >= 0, got {self.nodata_filled!r}")
        object.__setattr__(self, "nodata_filled", int(self.nodata_filled))

    @property
    def crs(self) -> CRS:
        return parse_crs(self.crs_wkt)

    @property
    def crs_label(self) -> str:
        """``EPSG:N`` where the CRS has a code, else its name."""
        code = self.crs.to_epsg()
        return f"EPSG:{code}" if code else str(self.crs.name)

    @property
    def metres_per_unit(self) -> float:
        """Length of one CRS unit in metres (1 for UTM, 0.3048006 for US survey feet)."""
        return float(self.crs.axis_info[0].unit_conversion_factor)

    def to_world(self, x: Any, y: Any) -> tuple[np.ndarray, np.ndarray]:
        """Map metres -> CRS coordinates."""
        k = self.metres_per_unit
        return self.origin[0] + np.asarray(x, dtype=np.float64) / k, self.origin[1] + np.asarray(y, dtype=np.float64) / k

    def from_world(self, wx: Any, wy: Any) -> tuple[np.ndarray, np.ndarray]:
        """CRS coordinates -> map metres."""
        k = self.metres_per_unit
        return (np.asarray(wx, dtype=np.float64) - self.origin[0]) * k, (np.asarray(wy, dtype=np.float64) - self.origin[1]) * k

    def to_lonlat(self, x: Any, y: Any) -> tuple[np.ndarray, np.ndarray]:
        """Map metres -> WGS84 longitude and latitude in degrees (vectorised)."""
        lon, lat = _transformer(self.crs_wkt, inverse=False).transform(*self.to_world(x, y))
        return np.asarray(lon, dtype=np.float64), np.asarray(lat, dtype=np.float64)

    def from_lonlat(self, lon: Any, lat: Any) -> tuple[np.ndarray, np.ndarray]:
        """WGS84 longitude and latitude in degrees -> map metres (vectorised); no check against the map."""
        lon, lat = np.asarray(lon, dtype=np.float64), np.asarray(lat, dtype=np.float64)
        wx, wy = _transformer(self.crs_wkt, inverse=True).transform(lon, lat)
        return self.from_world(wx, wy)

    def bounds_lonlat(self, size_m: tuple[float, float]) -> tuple[float, float, float, float]:
        """(west, south, east, north) in degrees of a map of ``size_m`` (east, north) metres: the
        envelope of its edges, densified, since a projected rectangle's edges curve in lon/lat."""
        x0, y0 = self.to_world(0.0, 0.0)
        x1, y1 = self.to_world(*size_m)
        w, s, e, n = _transformer(self.crs_wkt, inverse=False).transform_bounds(
            float(x0), float(y0), float(x1), float(y1), densify_pts=21)
        return float(w), float(s), float(e), float(n)

    def summary(self, size_m: tuple[float, float]) -> dict[str, Any]:
        """What ``noe terrain info`` and the server tell about the geo-reference."""
        return {
            "crs": self.crs_label,
            "crs_name": str(self.crs.name),
            "origin": list(self.origin),
            "bounds_lonlat": list(self.bounds_lonlat(size_m)),
            "vertical_datum": self.vertical_datum,
            "nodata_filled": self.nodata_filled,
        }


def map_xy(emap: Any, lon: float, lat: float) -> tuple[float, float]:
    """The map x, y of a WGS84 point; one-line errors for a map without geo-reference or a point off it."""
    for name, value in (("lon", lon), ("lat", lat)):
        if not isinstance(value, (int, float, np.floating, np.integer)) or not math.isfinite(value):
            raise GeoError(f"{name} must be a finite number of degrees, got {value!r}")
    if not (-180.0 <= lon <= 180.0 and -90.0 <= lat <= 90.0):
        raise GeoError(f"lat {lat}, lon {lon} is not a place on the Earth (lat within +-90, lon within +-180)")
    geo = require_geo(emap)
    x, y = geo.from_lonlat(lon, lat)
    if not (np.isfinite(x) and np.isfinite(y)) or not emap.contains(float(x), float(y)):
        w, s, e, n = geo.bounds_lonlat(emap.size_m)
        raise GeoError(f"lat {lat:.6f}, lon {lon:.6f} is outside the map (lon {w:.5f}..{e:.5f}, "
                       f"lat {s:.5f}..{n:.5f})")
    return float(x), float(y)


def point_xyz(emap: Any, name: str, point: Any) -> tuple[float, float, float | None]:
    """Map x, y and absolute z (None: not given) of a request's point, given as map ``x, y[, z]`` or as
    WGS84 ``lat, lon[, alt_m]`` (any object with those attributes, missing ones read as None)."""
    x, y, z = (getattr(point, k, None) for k in ("x", "y", "z"))
    lat, lon, alt = (getattr(point, k, None) for k in ("lat", "lon", "alt_m"))
    metric, geographic = (x is not None or y is not None), (lat is not None or lon is not None)
    if metric == geographic:
        raise GeoError(f"{name} needs either x and y (map metres) or lat and lon (degrees), "
                       f"{'not both' if metric else 'got neither'}")
    if metric:
        if x is None or y is None or alt is not None:
            raise GeoError(f"{name} in map metres is x, y and optionally z (alt_m goes with lat, lon)")
        return float(x), float(y), z
    if lat is None or lon is None or z is not None:
        raise GeoError(f"{name} in degrees is lat, lon and optionally alt_m (z goes with x, y)")
    gx, gy = map_xy(emap, lon, lat)
    return gx, gy, alt


def require_geo(emap: Any) -> GeoReference:
    """The map's geo-reference; a one-line error for a map in a local frame only."""
    if emap.geo is None:
        raise GeoError("this terrain has no geo-reference (no CRS): give points as map x, y in metres, or import "
                       "the DEM with its CRS (noe terrain import)")
    return emap.geo


def path_geo(emap: Any, positions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N, 3) [lon, lat, altitude above the datum] and (N,) height above the terrain of map positions (N, 3)."""
    p = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    lon, lat = require_geo(emap).to_lonlat(p[:, 0], p[:, 1])
    agl = p[:, 2] - np.asarray(emap.elevation(p[:, 0], p[:, 1]), dtype=np.float64)
    return np.column_stack([lon, lat, p[:, 2]]), agl


def _short(text: str) -> str:
    return text if len(text) <= 60 else text[:57] + "..."
