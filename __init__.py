"""Street2GIS QGIS plugin.

QGIS (and qgis_process) call ``classFactory(iface)``; ``iface`` is None when
headless. Nothing here imports qgis at module import time, so the core
(``algorithms/``, ``capture/``, ``models/``) imports without QGIS.
"""


def classFactory(iface):  # noqa: N802 (QGIS's name)
    # The packages `make setup` put in .venv, or the install dialog in deps/,
    # become importable before any algorithm checks for them.
    from .plugin.dependencies import add_dependency_paths
    add_dependency_paths()
    from .plugin.street2gis_plugin import Street2GisPlugin
    return Street2GisPlugin(iface)
