"""Map projections shared by every step: the metric CRS that distances, areas
and rasters are computed in (DESIGN.md "Space and time")."""
from __future__ import annotations

from pyproj.aoi import AreaOfInterest
from pyproj.database import query_utm_crs_info


def utm_epsg(*, lat: float, lon: float) -> int:
    """EPSG code of the WGS 84 / UTM zone holding (lat, lon). Keyword-only:
    lat/lon order is the classic swap."""
    infos = query_utm_crs_info(datum_name="WGS 84",
                               area_of_interest=AreaOfInterest(lon, lat, lon, lat))
    for info in infos:
        code = int(info.code)
        if 32601 <= code <= 32760:
            return code
    zone = int((lon + 180.0) // 6.0) % 60 + 1     # fallback: the standard formula
    return (32600 if lat >= 0 else 32700) + zone
