"""Where the plugin's Python packages come from, in desktop QGIS and headless.

QGIS runs the plugin in its own Python (Debian: /usr/bin/python3), which does
not see the packages ``make setup`` put into the checkout's ``.venv``. Two
places are added to ``sys.path`` (appended, so QGIS's own numpy, GDAL,
rasterio... always win):

- the checkout's ``.venv`` site-packages, only when that venv was made for the
  same Python major.minor as the one running QGIS (compiled wheels are tied to
  it);
- the plugin-local dependency folder ``deps/python3.X`` that the install
  dialog fills with ``pip install --target`` under ``constraints.txt``.

Nothing here installs or downloads anything, and nothing imports qgis: it runs
at ``classFactory`` time, headless (qgis_process) included.
"""
from __future__ import annotations

import configparser
import os
import re
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

PLUGIN_ROOT = Path(__file__).resolve().parents[1]
PYTHON_TAG = f"python{sys.version_info[0]}.{sys.version_info[1]}"


def local_dependency_folder(plugin_root: Path = PLUGIN_ROOT) -> Path:
    """The plugin-local folder the install dialog writes to (per Python version)."""
    return Path(plugin_root) / "deps" / PYTHON_TAG


def venv_site_packages(plugin_root: Path = PLUGIN_ROOT) -> Path | None:
    """The checkout's .venv site-packages when its Python matches this one, else None."""
    venv = Path(plugin_root) / ".venv"
    cfg = venv / "pyvenv.cfg"
    site = venv / "lib" / PYTHON_TAG / "site-packages"
    if not (cfg.is_file() and site.is_dir()):
        return None
    parser = configparser.ConfigParser()
    parser.read_string("[venv]\n" + cfg.read_text(errors="replace"))
    version = parser["venv"].get("version", parser["venv"].get("version_info", ""))
    return site if version.split(".")[:2] == [str(n) for n in sys.version_info[:2]] else None


def dependency_paths(plugin_root: Path = PLUGIN_ROOT) -> list[Path]:
    """The existing folders that may hold the plugin's packages, in search order."""
    candidates = [venv_site_packages(plugin_root), local_dependency_folder(plugin_root)]
    return [p for p in candidates if p is not None and p.is_dir()]


def add_dependency_paths(plugin_root: Path = PLUGIN_ROOT) -> list[str]:
    """Append the dependency folders to sys.path (once each); returns those added."""
    added = []
    for path in map(str, dependency_paths(plugin_root)):
        if path not in sys.path:
            sys.path.append(path)
            added.append(path)
    if added:
        import importlib
        importlib.invalidate_caches()
    return added


@dataclass
class InstallPlan:
    """What the install dialog proposes: pip requirement lines (pinned from
    requirements.txt) and the packages pip must not install (Debian's
    GDAL-linked builds, which only the system's package manager provides)."""
    pip_requirements: list
    system_packages: list
    target: Path
    constraints: Path


def _requirement_name(line: str) -> str:
    return re.split(r"[<>=!~ ;\[]", line.strip(), maxsplit=1)[0].lower()


def install_plan(packages, plugin_root: Path = PLUGIN_ROOT) -> InstallPlan:
    """Split missing pip package names into pinned pip lines and system-only packages."""
    pinned = {}
    requirements = Path(plugin_root) / "requirements.txt"
    for line in requirements.read_text().splitlines() if requirements.is_file() else []:
        line = line.split("#", 1)[0].strip()
        if line:
            pinned[_requirement_name(line)] = line
    pip_lines, system = [], []
    for name in dict.fromkeys(packages):
        (pip_lines.append(pinned[name.lower()]) if name.lower() in pinned else system.append(name))
    return InstallPlan(pip_lines, system, local_dependency_folder(plugin_root),
                       Path(plugin_root) / "constraints.txt")


def python_candidates() -> list[str]:
    """Interpreters that may be the one running QGIS (sys.executable is often
    the qgis binary itself, or a shim on PATH)."""
    major_minor = f"{sys.version_info[0]}.{sys.version_info[1]}"
    prefix = Path(sys.exec_prefix)
    names = [prefix / "bin" / f"python{major_minor}", prefix / "bin" / "python3",
             prefix / "python.exe", prefix / "python3.exe",  # OSGeo4W / the Windows installer
             getattr(sys, "_base_executable", ""), sys.executable]
    return [str(p) for p in dict.fromkeys(names) if p and os.path.isfile(p)]


def find_python(candidates=None) -> str | None:
    """The first interpreter of this Python's major.minor that has pip, or None."""
    want = f"{sys.version_info[0]}.{sys.version_info[1]}"
    probe = "import sys, pip; print('%d.%d' % sys.version_info[:2])"
    for python in python_candidates() if candidates is None else candidates:
        try:
            out = subprocess.run([python, "-c", probe], capture_output=True, text=True, timeout=30)
        except (OSError, subprocess.SubprocessError):
            continue
        if out.returncode == 0 and out.stdout.strip() == want:
            return python
    return None


def pip_arguments(plan: InstallPlan) -> list[str]:
    """Arguments after ``python`` for the install: into the plugin-local folder,
    pinned, numpy held below 2 by constraints.txt."""
    args = ["-m", "pip", "install", "--disable-pip-version-check", "--no-input", "--progress-bar", "off",
            "--upgrade", "--target", str(plan.target)]
    if plan.constraints.is_file():
        args += ["-c", str(plan.constraints)]
    return args + list(plan.pip_requirements)
