"""Satellite tiles from any GDAL raster orthophoto (rasterio windowed reads).

The working grid is metric: the orthophoto's own CRS when it is projected,
else (degrees) the WGS 84 / UTM zone of its centre, read through a
WarpedVRT on the fly. A raster without a CRS is refused."""
from __future__ import annotations

import math

import numpy as np

from ..geo import utm_epsg
from ..progress import UserError


class Orthophoto:
    def __init__(self, path):
        import rasterio
        from rasterio.vrt import WarpedVRT
        from rasterio.warp import transform_bounds
        try:
            self.src = rasterio.open(str(path))
        except Exception as err:
            raise UserError(f"Cannot open the orthophoto {path} as a raster: {err}") from err
        self.path = str(path)
        if self.src.crs is None:
            self.src.close()
            raise UserError(f"The orthophoto {path} has no CRS, so its pixels cannot be placed on the "
                            "map. Assign its CRS first (QGIS 'Assign projection' or "
                            "`gdal_edit.py -a_srs EPSG:…`).")
        if self.src.count < 3:
            self.src.close()
            raise UserError(f"The orthophoto {path} has {self.src.count} band(s); an RGB image (3 bands) "
                            "is needed.")
        self.reprojected = bool(self.src.crs.is_geographic)
        if self.reprojected:
            w, s, e, n = transform_bounds(self.src.crs, "EPSG:4326", *self.src.bounds)
            self.crs = rasterio.crs.CRS.from_epsg(utm_epsg(lat=(s + n) / 2, lon=(w + e) / 2))
            self.ds = WarpedVRT(self.src, crs=self.crs, resampling=rasterio.enums.Resampling.bilinear)
        else:
            self.crs = self.src.crs
            self.ds = self.src
        self.bounds = tuple(self.ds.bounds)   # left, bottom, right, top in the working CRS
        self.nodata = self.src.nodata

    def close(self):
        if self.ds is not self.src:
            self.ds.close()
        self.src.close()

    def contains(self, x, y):
        left, bottom, right, top = self.bounds
        return left <= x <= right and bottom <= y <= top

    def read(self, x0, y0, cell, rows, cols):
        """RGB uint8 (3, rows, cols) of the grid with upper-left corner (x0, y0)
        and ``cell`` metres, plus a bool mask of pixels the orthophoto covers."""
        from rasterio.enums import Resampling
        from rasterio.windows import from_bounds
        left, bottom, right, top = self.bounds
        rgb = np.zeros((3, rows, cols), np.uint8)
        valid = np.zeros((rows, cols), bool)
        # part of the grid inside the orthophoto, in whole cells
        c0 = max(0, int(math.ceil((left - x0) / cell - 1e-6)))
        c1 = min(cols, int(math.floor((right - x0) / cell + 1e-6)))
        r0 = max(0, int(math.ceil((y0 - top) / cell - 1e-6)))
        r1 = min(rows, int(math.floor((y0 - bottom) / cell + 1e-6)))
        if c1 <= c0 or r1 <= r0:
            return rgb, valid
        win = from_bounds(x0 + c0 * cell, y0 - r1 * cell, x0 + c1 * cell, y0 - r0 * cell,
                          transform=self.ds.transform)
        res = abs(self.ds.transform.a)
        resampling = Resampling.average if res < cell * 0.9 else Resampling.bilinear
        data = self.ds.read([1, 2, 3], window=win, out_shape=(3, r1 - r0, c1 - c0), resampling=resampling,
                            masked=True)
        mask = ~np.ma.getmaskarray(data).any(0)
        vals = np.ma.getdata(data)
        if vals.dtype != np.uint8:
            vals = np.clip(vals, 0, 255)
        rgb[:, r0:r1, c0:c1] = vals.astype(np.uint8)
        valid[r0:r1, c0:c1] = mask & (vals.astype(np.int64).sum(0) > 0 if self.reprojected else True)
        return rgb, valid
