"""``python capture ...`` from the plugin folder, or ``python -m
street2gis.capture ...`` where the plugin is installed (capture/cli.py)."""
import sys

if __package__ in (None, ""):
    # Run as a folder: load the plugin folder as the package ``street2gis``
    # (its modules import each other relatively), without QGIS.
    import importlib.util
    from pathlib import Path

    _root = Path(__file__).resolve().parents[1]
    if "street2gis" not in sys.modules:
        _spec = importlib.util.spec_from_file_location(
            "street2gis", _root / "__init__.py", submodule_search_locations=[str(_root)])
        _mod = importlib.util.module_from_spec(_spec)
        sys.modules["street2gis"] = _mod
        _spec.loader.exec_module(_mod)
    from street2gis.capture.cli import main
else:
    from .cli import main

sys.exit(main())
