"""The plugin, the provider and qgis_process, end to end."""
import configparser
from pathlib import Path

from .conftest import ROOT, qgis_process_json


def test_metadata_declares_a_processing_provider():
    meta = configparser.ConfigParser()
    meta.read(ROOT / "metadata.txt")
    general = meta["general"]
    assert general["name"] == "Street2GIS"
    assert general["hasProcessingProvider"] == "yes"
    assert general["qgisMinimumVersion"] == "3.22"


def test_provider_registers_algorithms_with_help(qgis_app):
    from qgis.core import QgsApplication
    provider = QgsApplication.processingRegistry().providerById("street2gis")
    assert provider is not None
    ids = {alg.id() for alg in provider.algorithms()}
    assert "street2gis:simulate_recording" in ids
    for alg in provider.algorithms():
        assert len(alg.shortHelpString()) > 80, f"{alg.id()} has no help text"
        assert alg.group(), f"{alg.id()} has no group"


def test_plugin_loads_headless_without_iface(qgis_app):
    from qgis.core import QgsApplication
    import street2gis
    from street2gis.processing_provider.provider import Street2GisProvider
    registry = QgsApplication.processingRegistry()
    registry.removeProvider(registry.providerById("street2gis"))
    try:
        plugin = street2gis.classFactory(None)
        plugin.initProcessing()   # what qgis_process calls
        plugin.initGui()          # must not touch iface when there is none
        assert registry.providerById("street2gis") is not None
        plugin.unload()
        assert registry.providerById("street2gis") is None
    finally:
        if registry.providerById("street2gis") is None:
            registry.addProvider(Street2GisProvider())


def test_core_never_imports_qgis():
    for folder in ("algorithms", "capture", "models"):
        for path in (ROOT / folder).rglob("*.py"):
            text = path.read_text()
            assert "from qgis" not in text and "import qgis" not in text, path


def test_qgis_process_lists_the_provider():
    rc, data, log = qgis_process_json("list")
    assert rc == 0, log
    assert "street2gis" in data["providers"], log
    algs = data["providers"]["street2gis"]["algorithms"]
    assert "street2gis:simulate_recording" in algs


def test_qgis_process_reports_bad_input_clearly(tmp_path):
    rc, data, log = qgis_process_json("run", "street2gis:simulate_recording", "--",
                                      f"OUTPUT={tmp_path / 'out'}", "ROUTE_LENGTH=-5")
    assert rc != 0
    assert "ROUTE_LENGTH" in log or "Route length" in log
    assert not (tmp_path / "out" / "recording").exists()


def test_model_paths_and_one_image_settings_are_advanced(qgis_app):
    from qgis.core import QgsApplication, QgsProcessingParameterDefinition
    from street2gis.processing_provider.provider import Street2GisProvider
    registry = QgsApplication.processingRegistry()
    if registry.providerById("street2gis") is None:
        registry.addProvider(Street2GisProvider())
    alg = registry.algorithmById("street2gis:street_to_gis")
    advanced = {p.name() for p in alg.parameterDefinitions()
                if p.flags() & QgsProcessingParameterDefinition.FlagAdvanced}
    assert {"DEPTH_MODEL", "CROSS_VIEW_MODEL", "FEATURES_MODEL", "LATITUDE", "HFOV"} <= advanced
    assert "INPUT" not in advanced and "ORTHOPHOTO" not in advanced
