"""Build the plugin ZIP for the QGIS plugin repository (`make package`).

The ZIP holds one folder, ``street2gis/``, with what runs inside QGIS: the
plugin root files, plugin/, processing_provider/, capture/, the modules of
algorithms/ and models/ that those import (found by reading the imports with
``ast``: the fine-tuning the toolbox runs ships with the trainers it shares
with `make train`, while `make train`-only and evaluation-only modules stay out
without a list to keep up to date), the shipped models (.onnx, .model3), the
docs, LICENSE and the requirements the install dialog pins from. Tests, bench
and scripts are left out. Files come from ``git ls-files`` (tracked
and untracked, less what .gitignore excludes: no venv, build or cache) when the
checkout is a git repository.

    python scripts/package.py [--output DIR] [--release]

``--release`` refuses to build while metadata.txt still has placeholder
(example.org) addresses.
"""
from __future__ import annotations

import argparse
import ast
import configparser
import subprocess
import sys
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PLUGIN_FOLDER = "street2gis"
ROOT_FILES = ("__init__.py", "metadata.txt", "LICENSE", "icon.svg", "README.md", "requirements.txt",
              "constraints.txt")
WHOLE_PACKAGES = ("plugin", "processing_provider", "capture")   # shipped whole: the entry points
IMPORTED_PACKAGES = ("algorithms", "models")                  # shipped as far as the entry points import
SHIPPED_SUFFIXES = {"models": (".onnx", ".model3"), "docs": (".md", ".png", ".svg", ".jpg")}
PLACEHOLDER = "example.org"


def tracked_files(root: Path) -> list[str]:
    """Relative paths of the checkout's files that git does not ignore."""
    try:
        out = subprocess.run(["git", "-C", str(root), "ls-files", "-z", "--cached", "--others",
                              "--exclude-standard"], capture_output=True, check=True)
        names = [n for n in out.stdout.decode().split("\0") if n]
        return sorted(set(n for n in names if (root / n).is_file()))
    except (OSError, subprocess.CalledProcessError):
        return sorted(str(p.relative_to(root)) for p in root.rglob("*") if p.is_file())


def _module_of(path: str) -> str:
    parts = list(Path(path).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(root: Path, path: str, known: set) -> set:
    """The plugin modules one file imports (relative and absolute, in-function included)."""
    module = _module_of(path)
    package = module if path.endswith("__init__.py") else module.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse((root / path).read_text(), path)):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".") if package else []
                base = base[:len(base) - (node.level - 1)] if node.level > 1 else base
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
                target = target[len(PLUGIN_FOLDER) + 1:] if target.startswith(PLUGIN_FOLDER + ".") else target
            names = [f"{target}.{a.name}" if target else a.name for a in node.names]
            found.update(n for n in [target, *names] if n in known)
        elif isinstance(node, ast.Import):
            found.update(a.name for a in node.names if a.name in known)
    return found


def shipped_files(root: Path = ROOT) -> list[str]:
    files = tracked_files(root)
    python = {_module_of(f): f for f in files if f.endswith(".py")}
    known = set(python)
    entry = [f for f in files if f in ROOT_FILES and f.endswith(".py")]
    entry += [f for f in files if f.endswith(".py") and f.split("/")[0] in WHOLE_PACKAGES]
    keep, todo = set(), list(entry)
    while todo:  # the import closure of the entry points, with each module's parent packages
        f = todo.pop()
        if f in keep:
            continue
        keep.add(f)
        module = _module_of(f)
        parents = [".".join(module.split(".")[:i]) for i in range(1, module.count(".") + 1)]
        todo += [python[m] for m in _imports(root, f, known) | set(parents) if m in python]
    for f in files:
        top = f.split("/")[0]
        if f in ROOT_FILES or (top in SHIPPED_SUFFIXES and f.endswith(SHIPPED_SUFFIXES[top])):
            keep.add(f)
        elif top in IMPORTED_PACKAGES + WHOLE_PACKAGES and not f.endswith(".py") and "/tests/" not in f:
            keep.add(f)  # data files beside the code (JSON tables, QML, icons)
    return sorted(keep)


def metadata(root: Path = ROOT):
    parser = configparser.ConfigParser(interpolation=None)
    parser.read(root / "metadata.txt")
    return parser["general"]


def placeholders(root: Path = ROOT) -> list[str]:
    """metadata.txt keys whose value is still a placeholder address."""
    return [k for k, v in metadata(root).items() if PLACEHOLDER in v]


def build(output_dir: Path, root: Path = ROOT) -> Path:
    version = metadata(root)["version"]
    output_dir.mkdir(parents=True, exist_ok=True)
    zip_path = output_dir / f"{PLUGIN_FOLDER}-{version}.zip"
    tmp = zip_path.with_name(f".{zip_path.name}.tmp")
    try:
        with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as zf:
            for rel in shipped_files(root):
                zf.write(root / rel, f"{PLUGIN_FOLDER}/{rel}")
        tmp.replace(zip_path)
    finally:
        tmp.unlink(missing_ok=True)
    return zip_path


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--output", type=Path, default=ROOT / ".build")
    parser.add_argument("--release", action="store_true", help="refuse placeholder addresses")
    args = parser.parse_args(argv)
    left = placeholders()
    if left and args.release:
        sys.exit(f"metadata.txt still has placeholder addresses in: {', '.join(left)}. Fill them in first.")
    zip_path = build(args.output)
    with zipfile.ZipFile(zip_path) as zf:
        size = sum(i.compress_size for i in zf.infolist())
        count = len(zf.infolist())
    print(f"{zip_path}: {count} files, {size / 1e6:.1f} MB")
    if left:
        print(f"warning: metadata.txt placeholders to fill in before publishing: {', '.join(left)}")


if __name__ == "__main__":
    main()
