"""The sidewalk evaluation of record (docs/sidewalks_eval.json, written by
`bench/bench_sidewalks.py --evaluate` on the simulated sessions of worlds 11-15 and
41-52, traffic and camera effects on): it is of the models that ship, its worlds are
none the models trained on, and it holds what docs/sidewalks.md says of issue 18's
targets: every sensor's Dice above the thesis's and the fused polygons' IoU at 0.75 or
more on every world. Re-run the evaluation after retraining a mask model, or this fails."""
import json
import re
from pathlib import Path

import pytest

from street2gis.algorithms.sidewalks.masks import SENSORS
from street2gis.bench.bench_sidewalks import shipped_digests

from .test_segment_sidewalks import DICE_MIN as THESIS_DICE      # the thesis's Dice per sensor

ROOT = Path(__file__).resolve().parents[1]
RECORD = ROOT / "docs" / "sidewalks_eval.json"
POLYGON_IOU = 0.75


@pytest.fixture(scope="module")
def record():
    return json.loads(RECORD.read_text())


def test_the_record_is_of_the_shipped_models(record):
    shipped = shipped_digests()
    for s in SENSORS:
        assert record["models"][s] == shipped[s], f"{s}: re-run bench/bench_sidewalks.py --evaluate"


def test_the_evaluation_worlds_are_not_training_worlds(record):
    from street2gis.models.train_sidewalks import TRAIN_SEEDS, VAL_SEEDS
    seeds = {int(re.search(r"-s(\d+)-", w).group(1)) for w in record["eval_worlds"]}
    assert len(seeds) == len(record["eval_worlds"]) >= 5
    for s in SENSORS:
        assert not seeds & (set(TRAIN_SEEDS[s]) | set(VAL_SEEDS[s]))


def test_the_worlds_hold_the_targets_as_documented(record):
    worlds = record["worlds"]
    assert len(worlds) >= 17
    for world in worlds:
        assert "camera effects on" in world["truth"], world["world"]
        assert world["polygon_iou"]["corridor_m"] == 15.0
        for s in SENSORS:
            assert world["sensors"][s]["frames_scored"] >= 50, (world["world"], s)
            assert world["sensors"][s]["pooled"]["dice"] >= THESIS_DICE[s], (world["world"], s)
        assert world["polygon_iou"]["iou"] >= POLYGON_IOU, world["world"]
