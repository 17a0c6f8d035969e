"""Where desktop QGIS finds the plugin's packages (plugin/dependencies.py):
the checkout's .venv when its Python matches, a plugin-local folder, and the
pip command the install dialog proposes. Nothing here installs anything."""
import sys

from .conftest import ROOT


def _fake_plugin(tmp_path, venv_version):
    root = tmp_path / "street2gis"
    tag = f"python{sys.version_info[0]}.{sys.version_info[1]}"
    (root / ".venv" / "lib" / tag / "site-packages").mkdir(parents=True)
    (root / ".venv" / "pyvenv.cfg").write_text(f"home = /usr/bin\nversion = {venv_version}\n")
    (root / "requirements.txt").write_text("pyubx2==1.4.0\nonnxruntime==1.32.0  # inference\n")
    (root / "constraints.txt").write_text("numpy<2\n")
    return root


def test_venv_of_the_same_python_is_used(tmp_path):
    from street2gis.plugin import dependencies as deps
    root = _fake_plugin(tmp_path, "%d.%d.9" % sys.version_info[:2])
    assert deps.venv_site_packages(root) == root / ".venv" / "lib" / deps.PYTHON_TAG / "site-packages"
    assert deps.dependency_paths(root) == [deps.venv_site_packages(root)]
    deps.local_dependency_folder(root).mkdir(parents=True)
    assert deps.dependency_paths(root)[1] == root / "deps" / deps.PYTHON_TAG
    before = list(sys.path)
    try:
        added = deps.add_dependency_paths(root)
        assert added == [str(p) for p in deps.dependency_paths(root)]
        assert sys.path[:len(before)] == before          # appended: QGIS's own packages win
        assert deps.add_dependency_paths(root) == []     # once only
    finally:
        sys.path[:] = before


def test_venv_of_another_python_is_ignored(tmp_path):
    from street2gis.plugin import dependencies as deps
    root = _fake_plugin(tmp_path, "2.7.18")
    assert deps.venv_site_packages(root) is None
    assert deps.dependency_paths(root) == []


def test_install_plan_pins_pip_packages_and_names_system_ones(tmp_path):
    from street2gis.plugin import dependencies as deps
    root = _fake_plugin(tmp_path, "3.0")
    plan = deps.install_plan(["onnxruntime", "pyubx2", "rasterio", "onnxruntime"], root)
    assert plan.pip_requirements == ["onnxruntime==1.32.0", "pyubx2==1.4.0"]
    assert plan.system_packages == ["rasterio"]          # GDAL-linked: never from pip
    args = deps.pip_arguments(plan)
    assert args[:3] == ["-m", "pip", "install"]
    assert args[args.index("--target") + 1] == str(root / "deps" / deps.PYTHON_TAG)
    assert args[args.index("-c") + 1] == str(root / "constraints.txt")


def test_the_shipped_requirements_pin_every_pip_package_an_algorithm_names():
    from street2gis.plugin import dependencies as deps
    plan = deps.install_plan(["opencv-python-headless", "onnxruntime", "pyubx2", "pynmeagps", "exifread",
                              "pypcd4", "pyserial", "scipy", "scikit-image", "rasterio"], ROOT)
    assert len(plan.pip_requirements) == 7 and all("==" in line for line in plan.pip_requirements)
    assert sorted(plan.system_packages) == ["rasterio", "scikit-image", "scipy"]


def test_find_python_checks_the_version(tmp_path):
    from street2gis.plugin import dependencies as deps
    wrong = tmp_path / "python"
    wrong.write_text("#!/bin/sh\necho 2.7\n")
    wrong.chmod(0o755)
    assert deps.find_python([str(wrong)]) is None
    assert deps.find_python([str(wrong), sys.executable]) == sys.executable
