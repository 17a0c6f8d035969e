"""make demo: simulate a recording and run every Street2GIS algorithm on it
headless through scripts/qgis_process, printing where each output is."""
import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
QGIS_PROCESS = ROOT / "scripts" / "qgis_process"
HELSINKI = ROOT / "data" / "layouts" / "helsinki-centre.osm.pbf"   # © OpenStreetMap contributors, ODbL 1.0


def qgis_process(*args):
    proc = subprocess.run([str(QGIS_PROCESS), "--json", *args], capture_output=True, text=True)
    try:
        data = json.loads(proc.stdout[proc.stdout.index("{"):])
    except ValueError:
        data = None
    return proc.returncode, data, proc.stderr


def registered():
    rc, data, err = qgis_process("list")
    if rc != 0 or data is None or "street2gis" not in data["providers"]:
        sys.exit(f"the street2gis provider is not available in qgis_process:\n{err}")
    return set(data["providers"]["street2gis"]["algorithms"])


def steps(out):
    """(algorithm id, parameters) in pipeline order; later steps read earlier outputs."""
    sim = out / "sim"
    return [
        ("street2gis:simulate_recording",
         {"OUTPUT": sim, "SEED": 1, "ROUTE_LENGTH": 600, "SEASON": "summer", "DIRECTION": "both"}),
        ("street2gis:import_recording",
         {"INPUT": sim / "recording", "OUTPUT": out / "session.gpkg"}),
        ("street2gis:sync_streams", {"INPUT": out / "session.gpkg"}),
        ("street2gis:detect_audio_events",
         {"INPUT": out / "session.gpkg", "OUTPUT": out / "audio_events.gpkg", "REPORT": out / "audio_events.html"}),
        ("street2gis:segment_sidewalks",
         {"INPUT": out / "session.gpkg", "SENSOR": "all", "MAX_FRAMES": 60,
          "ORTHOPHOTO": sim / "world" / "orthophoto.tif", "OUTPUT": out / "sidewalks.gpkg",
          "OUTPUT_COVERAGE": out / "sidewalks_coverage.tif", "REPORT": out / "sidewalks.html"}),
        ("street2gis:calibrate_lidar_camera",
         {"INPUT": sim / "recording" / "calibration", "OUTPUT": out / "extrinsics.json",
          "OVERLAY": out / "calibration_overlay.png"}),
        ("street2gis:capture",
         {"CONFIG": ROOT / "capture" / "example_sim_config.json", "DURATION": 5,
          "OUTPUT": out / "capture"}),
        ("street2gis:import_recording", {"INPUT": out / "capture", "OUTPUT": out / "capture_session.gpkg"}),
        ("street2gis:street_to_gis",
         {"INPUT": out / "session.gpkg", "ORTHOPHOTO": sim / "world" / "orthophoto.tif",
          "OUTPUT_CLASSES": out / "gis" / "classes.tif", "OUTPUT_ELEVATION": out / "gis" / "elevation.tif",
          "OUTPUT_POLYGONS": out / "gis" / "polygons.gpkg"}),
        ("street2gis:raster_to_polygons",
         {"INPUT": sim / "world" / "classes.tif", "OUTPUT": out / "reference_polygons.gpkg"}),
        ("street2gis:evaluate_gis",
         {"GENERATED": out / "gis" / "classes.tif", "REFERENCE": sim / "world" / "reference.gpkg",
          "OUTPUT_FOLDER": out / "evaluation"}),
        # street2sat: map one sweep clockwise, localize the counter-clockwise sweep of the same world
        ("street2gis:simulate_recording",
         {"OUTPUT": out / "map_run", "SEED": 1, "ROUTE_LENGTH": 300, "DIRECTION": "clockwise"}),
        ("street2gis:simulate_recording",
         {"OUTPUT": out / "query_run", "SEED": 1, "ROUTE_LENGTH": 300, "DIRECTION": "counterclockwise"}),
        ("street2gis:import_recording",
         {"INPUT": out / "map_run" / "recording", "OUTPUT": out / "map_session.gpkg"}),
        ("street2gis:import_recording",
         {"INPUT": out / "query_run" / "recording", "OUTPUT": out / "query_session.gpkg"}),
        ("street2gis:build_tilemap", {"INPUT": out / "map_session.gpkg", "OUTPUT": out / "tilemap.gpkg"}),
        ("street2gis:localize_images",
         {"INPUT": out / "query_session.gpkg", "TILEMAP": out / "tilemap.gpkg", "METHOD": "improved",
          "TRUTH": out / "query_run" / "world" / "truth.json", "OUTPUT": out / "localized.gpkg",
          "REPORT": out / "localization_report.json"}),
        # A real layout: central Helsinki from OpenStreetMap (default extent, docs/layouts.md)
        ("street2gis:simulate_recording",
         {"OUTPUT": out / "helsinki", "SEED": 1, "ROUTE_LENGTH": 600, "DIRECTION": "clockwise",
          "LAYOUT": HELSINKI}),
    ]


def main():
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--output", default=str(ROOT / "demo"))
    out = Path(parser.parse_args().output).resolve()
    out.mkdir(parents=True, exist_ok=True)
    available = registered()
    for alg_id, params in steps(out):
        if alg_id not in available:
            print(f"-- {alg_id}: not in this version yet, skipped")
            continue
        missing = [v for k, v in params.items() if k in ("INPUT", "GENERATED") and not Path(v).exists()]
        if missing:
            print(f"-- {alg_id}: skipped, its input {missing[0]} was not made by an earlier step")
            continue
        args = ["run", alg_id, "--"] + [f"{k}={v}" for k, v in params.items()]
        start = time.time()
        rc, data, err = qgis_process(*args)
        if rc != 0:
            sys.exit(f"!! {alg_id} failed:\n{err}")
        print(f"== {alg_id} ({time.time() - start:.1f} s)")
        for name, value in sorted((data or {}).get("results", {}).items()):
            print(f"   {name}: {value}")

    sys.path.insert(0, str(ROOT / ".build" / "pkg"))
    from street2gis.algorithms.simulation.preview import write_previews
    print("== previews (judge the realism of the simulated world)")
    for path in write_previews(out / "sim", out / "previews"):
        print(f"   {path}")
    if (out / "helsinki" / "world").is_dir():
        print("== previews of the Helsinki ride (map data © OpenStreetMap contributors, ODbL 1.0)")
        for path in write_previews(out / "helsinki", out / "previews_helsinki"):
            print(f"   {path}")


if __name__ == "__main__":
    main()
