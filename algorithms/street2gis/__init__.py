"""Street2GIS (METHOD.md §6): street image + position + orthophoto -> class
GeoTIFF, elevation GeoTIFF and polygons. Plain functions, no qgis."""
