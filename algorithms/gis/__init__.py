"""GIS outputs and their evaluation (issue 5): class raster -> polygons
(``raster_to_polygons``), map-comparison measures (``metrics``), the thesis's
image alignment and SSIM (``alignment``) and the evaluation report
(``evaluate``). Plain Python over GDAL/rasterio/OpenCV/scikit-image; no QGIS.

Import the submodules directly, e.g.
``from street2gis.algorithms.gis.raster_to_polygons import raster_to_polygons``.
"""
