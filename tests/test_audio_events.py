"""Audio events (issue 18) without QGIS: the street soundscape (classes,
seeding, Doppler, truth), log-mel features, onset detection, the classifier
contract with tiny generated ONNX models, geotagging on a session's
trajectory and the scoring."""
import json

import numpy as np
import pytest

from street2gis.algorithms.audio import evaluate as E
from street2gis.algorithms.audio.classify import AudioEventClassifier
from street2gis.algorithms.audio.event_classes import AUDIO_EVENT_CLASSES
from street2gis.algorithms.audio.events import detect_audio_events, find_events, utc_ns
from street2gis.algorithms.audio.features import LogMelSpec, log_mel, mel_filterbank
from street2gis.algorithms.audio.onsets import detect_segments
from street2gis.algorithms.progress import UserError
from street2gis.algorithms.simulation import audio_sim as A

NS = 1_000_000_000


def walking(duration_s, speed=4.5):
    t = np.linspace(-2.0, duration_s + 2.0, 500)
    return A.Listener(t_s=t, x=speed * np.clip(t, 0, None), y=np.zeros_like(t))


@pytest.fixture(scope="module")
def street():
    """40 s of street heard by a rider at 4.5 m/s (seed 3: not a training seed)."""
    listener = walking(40.0)
    rec, cam, truth = A.simulate_street_audio(40.0, listener, seed=3)
    return rec, cam, truth


def test_soundscape_has_twelve_classes_varied_and_seeded(street):
    assert len(AUDIO_EVENT_CLASSES) >= 12
    listener = walking(600.0)
    events = A.street_events(600.0, listener, seed=1)
    kinds = {e.kind for e in events}
    assert kinds == set(AUDIO_EVENT_CLASSES)
    distances = np.array([e.distance_m for e in events])
    assert distances.min() < 5 and distances.max() > 30           # near and far
    assert len({round(e.amplitude, 3) for e in events}) > len(events) // 2
    # two renders of different events of one class differ; the same seed gives the same bytes
    a = A.synthesize_source("dog_bark", 1)
    b = A.synthesize_source("dog_bark", 2)
    assert a.size != b.size or not np.allclose(a, b)
    rec, cam, truth = street
    rec2, cam2, truth2 = A.simulate_street_audio(40.0, walking(40.0), seed=3)
    assert rec.tobytes() == rec2.tobytes() and cam.tobytes() == cam2.tobytes()
    assert json.dumps(truth) == json.dumps(truth2)


def test_truth_lists_each_event(street):
    _, _, truth = street
    assert truth["events"]
    for e in truth["events"]:
        assert e["kind"] in AUDIO_EVENT_CLASSES and AUDIO_EVENT_CLASSES[e["code"]] == e["kind"]
        assert 0 < e["onset_s"] < e["end_s"] < 40.0
        assert e["camera_onset_s"] == pytest.approx(e["onset_s"] - truth["lag_s"])
        # the source lies at the stated distance from where the rider was at the onset
        assert np.hypot(e["source_x"] - e["listener_x"], e["source_y"] - e["listener_y"]) == \
            pytest.approx(e["distance_m"])
    onsets = [e["onset_s"] for e in truth["events"]]
    assert np.all(np.diff(onsets) > 0)


def test_doppler_of_a_moving_listener():
    """A 1 kHz source ahead of a rider at 10 m/s is heard at f (1 + v/c)."""
    clip = np.sin(2 * np.pi * 1000.0 * np.arange(2 * A.SOURCE_RATE) / A.SOURCE_RATE)
    listener = walking(10.0, speed=10.0)
    ev = A.StreetEvent(onset_s=2.0, kind="siren", duration_s=2.0, distance_m=60.0, bearing_deg=90.0,
                       amplitude=1.0)
    t = 2.2 + np.arange(48000) / 48000.0          # one second, inside the clip
    signal, inside = A.heard(t, clip, ev, listener)
    assert inside.all()
    spectrum = np.abs(np.fft.rfft(signal * np.hanning(signal.size), 8 * signal.size))
    heard_hz = np.argmax(spectrum) * 48000.0 / (8 * signal.size)
    assert heard_hz == pytest.approx(1000.0 * (1 + 10.0 / A.SPEED_OF_SOUND), abs=0.5)


def test_log_mel_puts_a_tone_in_its_band():
    spec = LogMelSpec()
    bank = mel_filterbank(spec)
    assert bank.shape == (spec.n_mels, spec.n_fft // 2 + 1)
    tone = 0.5 * np.sin(2 * np.pi * 1000.0 * np.arange(48000) / 48000.0)
    mel = log_mel(tone, 48000, spec)
    assert mel.shape == (spec.n_mels, 101)
    band = int(np.argmax(mel[:, 50]))
    assert band == int(np.argmax(bank[:, int(round(1000.0 / (spec.sample_rate / spec.n_fft)))]))


def test_onsets_found_within_a_quarter_second(street):
    rec, _, truth = street
    spec = LogMelSpec()
    segments = detect_segments(log_mel(rec / 32768.0, 48000, spec), spec.hop_s)
    found = [s.onset_frame * spec.hop_s for s in segments]
    pairs = E.match_onsets([e["onset_s"] for e in truth["events"]], found, 0.25)
    assert len(pairs) >= 0.9 * len(truth["events"])


# ------------------------------------------------------------ tiny models
def tiny_model(path, *, classes, waveform=False, outputs=None, task="audio_event_classification", log_mel_key=True):
    """A generated classifier: the mean of its input times a weight per class."""
    import onnx
    from onnx import TensorProto, helper

    from street2gis.algorithms.model_contract import ModelContract
    n_out = outputs or len(classes)
    shape = ["N", 16000] if waveform else ["N", 1, 64, 100]
    axes = [1] if waveform else [1, 2, 3]
    nodes = [helper.make_node("ReduceMean", ["x"], ["m"], axes=axes, keepdims=0),
             helper.make_node("Unsqueeze", ["m", "one"], ["m2"]),
             helper.make_node("MatMul", ["m2", "w"], ["scores"])]
    weights = helper.make_tensor("w", TensorProto.FLOAT, [1, n_out], np.linspace(-1, 1, n_out).tolist())
    one = helper.make_tensor("one", TensorProto.INT64, [1], [1])
    graph = helper.make_graph(nodes, "tiny", [helper.make_tensor_value_info("x", TensorProto.FLOAT, shape)],
                              [helper.make_tensor_value_info("scores", TensorProto.FLOAT, ["N", n_out])],
                              [weights, one])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 13)])
    entry = {"name": "x", "shape": [-1, 16000] if waveform else [-1, 1, 64, 100]}
    if waveform:
        entry["waveform"] = {"sample_rate": 16000, "start_s": 0.0}
    elif log_mel_key:
        entry.update(channels=["log_mel_db"], log_mel=LogMelSpec().to_dict(),
                     window={"start_s": -0.1, "reference": "absolute"}, normalisation={"mean": [0.0], "std": [10.0]})
    contract = ModelContract(task=task, inputs=[entry],
                             outputs=[{"name": "scores", "shape": [-1, n_out], "role": "class_logits"}],
                             classes={str(i): c for i, c in enumerate(classes)}, training_data="none", version="0")
    for key, value in contract.to_metadata().items():
        prop = model.metadata_props.add()
        prop.key, prop.value = key, value
    onnx.save(model, str(path))
    return path


def test_a_users_model_is_accepted_through_the_contract(street, tmp_path):
    pytest.importorskip("onnx")
    rec, _, truth = street
    samples = rec / 32768.0
    for waveform in (False, True):
        model = AudioEventClassifier(tiny_model(tmp_path / f"user{waveform}.onnx", waveform=waveform,
                                                classes=["quiet", "loud", "louder"]))
        assert model.classes == ["quiet", "loud", "louder"]
        found = find_events(samples, 48000, model)
        assert found.probabilities.shape == (len(found.onsets_s), 3)
        np.testing.assert_allclose(found.probabilities.sum(axis=1), 1.0, rtol=1e-5)


@pytest.mark.parametrize("problem, kwargs, message", [
    ("too few class names", dict(classes=["a", "b"], outputs=3), "3 scores"),
    ("no feature kind", dict(classes=["a", "b"], log_mel_key=False), "neither 'log_mel' nor 'waveform'"),
    ("another task", dict(classes=["a", "b"], task="street_depth"), "'street_depth' model"),
])
def test_a_model_that_does_not_fit_is_refused(street, tmp_path, problem, kwargs, message):
    pytest.importorskip("onnx")
    rec, _, _ = street
    with pytest.raises(UserError, match=message):
        model = AudioEventClassifier(tiny_model(tmp_path / "bad.onnx", **kwargs))
        find_events(rec / 32768.0, 48000, model)


# ------------------------------------------------------------ geotagging
def test_events_geotagged_on_the_session_trajectory(street, tmp_path):
    """A session whose recorder track starts at a known host time: each event
    sits where the (straight, 4.5 m/s) trajectory was at its onset."""
    pytest.importorskip("onnx")
    from street2gis.algorithms import session as S
    from street2gis.algorithms.geopackage import ogr_modules
    rec, _, truth = street
    A.write_wav(tmp_path / "recorder.wav", rec, 48000)
    start = utc_ns("2024-09-22T11:00:00Z")
    t = np.arange(-1.0, 45.0, 0.1)
    lat0, metres_per_deg = 58.38, 111_320.0
    traj = {"host_time_ns": start + np.round(t * NS).astype(np.int64), "lon": np.full(t.size, 26.72),
            "lat": lat0 + 4.5 * np.clip(t, 0, None) / metres_per_deg}
    session = tmp_path / "s.gpkg"
    S.write_session(session, traj, {}, info={"recording": str(tmp_path),
                                             "audio": {"recorder": "recorder.wav", "host_time_ns": int(start), "sample": 0}})
    model = tiny_model(tmp_path / "m.onnx", classes=["a", "b"])
    events = detect_audio_events(session=session, model=model, output=tmp_path / "events.gpkg")
    assert len(events.start_s) >= 0.9 * len(truth["events"])
    expect_lat = lat0 + 4.5 * np.clip(events.start_s, 0, None) / metres_per_deg
    np.testing.assert_allclose(events.lat, expect_lat, atol=0.05 / metres_per_deg)
    np.testing.assert_array_equal(events.host_time_ns, start + np.round(events.start_s * NS).astype(np.int64))
    layer = S.read_layer(session, S.AUDIO_EVENTS)            # the session's layer, its contract's fields
    assert set(S.AUDIO_EVENT_FIELDS) <= set(layer) and len(layer["class"]) == len(events.start_s)
    ogr, _ = ogr_modules()
    ds = ogr.Open(str(tmp_path / "events.gpkg"))
    out = ds.GetLayerByName("audio_events")
    names = [out.GetLayerDefn().GetFieldDefn(i).GetName() for i in range(out.GetLayerDefn().GetFieldCount())]
    assert {"class", "confidence", "start_s", "end_s", "host_time_ns", "top5"} <= set(names)
    assert out.GetFeatureCount() == len(events.start_s)


def test_scores_match_each_true_event_once():
    pairs = E.match_onsets([1.0, 2.0, 5.0], [1.1, 1.15, 4.6, 2.3], 0.25)
    assert pairs == [(0, 0)]
    scores = E.evaluate_events(true_onsets_s=[1.0, 3.0], true_classes=["a", "b"], true_lat=[58.0, 58.0],
                               true_lon=[26.0, 26.0], found_onsets_s=[1.05, 3.2], found_top5=[["a", "b"], ["a", "b"]],
                               found_lat=[58.00001, 58.0], found_lon=[26.0, 26.0])
    assert scores["recall"] == 1.0 and scores["top1"] == 0.5 and scores["top5"] == 1.0
    assert scores["position_error_m_max"] == pytest.approx(1.11, abs=0.01)


def test_quick_training_exports_a_classifier_the_step_accepts(tmp_path):
    pytest.importorskip("torch")
    from street2gis.models.train_audio_events import main
    classifier = AudioEventClassifier(main(tmp_path, quick=True))
    assert classifier.classes == list(AUDIO_EVENT_CLASSES) and classifier.kind == "log_mel"
    assert "seeds 1000" in classifier.model.contract.training_data
    probabilities = classifier.classify(np.zeros(48000, np.float32), 48000, [0.2, 0.5])
    assert probabilities.shape == (2, len(AUDIO_EVENT_CLASSES))
