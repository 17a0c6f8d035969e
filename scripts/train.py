"""make train: train every shipped model on simulated worlds and export it to
ONNX in models/ (with its contract). Not part of the tests.
Each trainer module has ``main(output_dir: Path, quick: bool) -> Path``."""
import argparse
import importlib
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / ".build" / "pkg"))

# (model name, trainer module): trainers append themselves here.
TRAINERS = [
    ("street_depth", "models.train_street_depth"),
    ("cross_view", "models.train_cross_view"),
    ("street2sat_generator", "models.train_street2sat_generator"),
    ("landmark_segmentation", "models.train_landmarks"),
    ("audio_events", "models.train_audio_events"),
    ("sidewalks", "models.train_sidewalks"),
]


def main():
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("models", nargs="*", help="names to train (default: all)")
    parser.add_argument("--quick", action="store_true", help="a tiny run to check the pipeline")
    parser.add_argument("--output", default=str(ROOT / "models"))
    args = parser.parse_args()
    for name, module in TRAINERS:
        if args.models and name not in args.models:
            continue
        start = time.time()
        print(f"== training {name}", flush=True)
        path = importlib.import_module(f"street2gis.{module}").main(Path(args.output), quick=args.quick)
        print(f"   {path} ({time.time() - start:.0f} s)", flush=True)


if __name__ == "__main__":
    main()
