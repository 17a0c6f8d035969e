"""Many sessions at once on Dask distributed (docs/scaling.md).

- ``inputs.py``: INPUT as semicolon-separated session GeoPackages or a folder of them.
- ``cluster.py``: WORKERS / SCHEDULER -> a Dask client (or none: in-process, as before),
  with clear messages for an unreachable scheduler and workers that lack the packages.
- ``tasks.py``: what runs on a worker (the core only, no QGIS): one frame's votes,
  one map tile's merge, one batch of generated views.
- ``votes.py``: street_to_gis's frames as per-frame tasks, merged per map tile into
  the mosaic so that it equals the single-process one cell for cell.
- ``views.py``: street2sat's generated views as per-batch tasks.
"""
