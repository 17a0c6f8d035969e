"""The layering of DESIGN.md, checked on the import graph read from the
source (tests/architecture.py): in-function imports count as much as the
ones at the top of a module."""
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import architecture as arch  # noqa: E402


def _show(items):
    return "\n".join(str(i) for i in items)


def test_the_graph_is_read():
    edges = arch.edges()
    # a few imports that must be seen, or the checks below prove nothing
    pairs = {(e.source, e.target) for e in edges}
    assert ("processing_provider.street_to_gis", "algorithms.street2gis.pipeline") in pairs or \
        any(s.startswith("processing_provider.") and t.startswith("algorithms.") for s, t in pairs)
    assert any(s.startswith("algorithms.simulation") and t == "algorithms.classes" for s, t in pairs)


def test_no_import_cycle():
    assert arch.cycles(arch.edges()) == []


def test_cycles_are_found():
    a, b = arch.Edge("x.a", "x.b", (), 1), arch.Edge("x.b", "x.a", (), 1)
    assert arch.cycles([a, b]) == [["x.a", "x.b"]]


def test_no_import_from_a_higher_layer():
    assert _show(arch.upward_imports(arch.edges())) == ""


def test_layers_are_ranked():
    assert arch.layer("algorithms.gis.metrics") < arch.layer("algorithms.simulation.world")
    assert arch.layer("algorithms.simulation.world") < arch.layer("models.train_cross_view")
    assert arch.layer("capture.recorder") < arch.layer("processing_provider.capture")
    bad = arch.upward_imports([arch.Edge("algorithms.street2sat.ground", "algorithms.street2gis.pipeline", (), 1),
                               arch.Edge("algorithms.io.gnss", "models.train_cross_view", (), 1)])
    assert len(bad) == 2


def test_no_private_name_across_packages():
    assert _show(arch.private_cross_package(arch.edges())) == ""


def test_class_table_written_once():
    assert arch.class_tables() == []


def test_one_toolbox_group_per_stage():
    """Each algorithm names its toolbox group; one spelling per group (no
    "Recording" beside "Recordings")."""
    import ast
    groups = {}
    for path in sorted((arch.ROOT / "processing_provider").glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Assign) and len(node.targets) == 1 and \
                    isinstance(node.targets[0], ast.Name) and node.targets[0].id in ("GROUP", "GROUP_ID") \
                    and isinstance(node.value, ast.Constant) and node.value.value:
                groups.setdefault(node.targets[0].id, {})[path.stem] = node.value.value
    names, ids = set(groups["GROUP"].values()), set(groups["GROUP_ID"].values())
    assert len(names) == len(ids)
    assert {n.lower() for n in names} == ids
    assert all(n.rstrip("s") not in names for n in names if n.endswith("s")), names


def test_test_files_are_named_one_way():
    """tests/test_<step>.py for a step's core (or core and Processing together);
    tests/test_<step>_processing.py for a file that only goes through Processing,
    and then test_<step>.py, where it exists, needs no QGIS."""
    uses_qgis = {}
    for path in (arch.ROOT / "tests").glob("test_*.py"):
        text = path.read_text()
        uses_qgis[path.stem] = any(k in text for k in ("qgis_app", "run_processing", "from qgis", "qgis_process"))
    for stem, qgis in uses_qgis.items():
        if stem.endswith("_processing"):
            assert qgis, f"{stem}.py is named for Processing but never goes through it"
            core = stem[:-len("_processing")]
            assert not uses_qgis.get(core, False), f"{core}.py beside {stem}.py must be the core half, without QGIS"
    assert not [s for s in uses_qgis if s.endswith("_core")], "core tests are test_<step>.py, not *_core"
