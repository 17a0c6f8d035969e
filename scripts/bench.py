"""make bench: run every bench/bench_*.py module's run() and print its figures."""
import importlib
import sys
import time
import traceback
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / ".build" / "pkg"))
sys.path.insert(0, str(ROOT))


def main(selected=()):
    modules = sorted(p.stem for p in (ROOT / "bench").glob("bench_*.py"))
    failed = []
    for name in modules:
        if selected and not any(s in name for s in selected):
            continue
        start = time.time()
        print(f"== {name}", flush=True)
        try:
            module = importlib.import_module(f"bench.{name}")
            for figure in module.run():
                if isinstance(figure, tuple):  # (name, value, baseline, unit)
                    from bench.common import Figure
                    name_, value, baseline, unit = figure[:4]
                    figure = Figure(name_, value, unit, "baseline", baseline)
                print("   " + figure.line(), flush=True)
        except Exception:  # one broken bench must not hide the others' figures
            failed.append(name)
            traceback.print_exc()
        print(f"   ({time.time() - start:.0f} s)", flush=True)
    if failed:
        sys.exit(f"bench modules that failed: {', '.join(failed)}")


if __name__ == "__main__":
    main(sys.argv[1:])
