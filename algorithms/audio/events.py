"""street2gis:detect_audio_events, the core: the recorder's track (from a
session, or a WAV file with a trajectory) -> onsets -> classes -> positions
on the trajectory at each onset's host time -> a point layer (and the
session's ``audio_events`` layer)."""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .. import session as S
from ..geopackage import atomic_gpkg, ogr_modules, write_columns
from ..io.audio import read_wav
from ..progress import SILENT, UserError
from ..sync import NS, geotag
from .classify import AudioEventClassifier
from .features import LogMelSpec, log_mel
from .onsets import OnsetSettings, detect_segments

TOP = 5


@dataclass
class AudioTrack:
    """The recorder's samples and the host time of its sample 0."""
    path: str
    samples: np.ndarray
    rate: int
    start_ns: int

    @property
    def duration_s(self) -> float:
        return self.samples.size / self.rate


@dataclass
class AudioEvents:
    start_s: np.ndarray          # onset, seconds on the recorder's track
    end_s: np.ndarray
    host_time_ns: np.ndarray     # the onset on the host clock
    probabilities: np.ndarray    # (N, classes)
    classes: list                # the model's class names, by code
    lat: np.ndarray
    lon: np.ndarray
    geotag: np.ndarray           # sync.geotag's flag
    source: str                  # the track's file
    model: str
    duration_s: float            # of the track
    loudness_db: np.ndarray = field(default_factory=lambda: np.zeros(0))   # every LOUDNESS_STEP_S
    log: list = field(default_factory=list)

    @property
    def codes(self) -> np.ndarray:
        return self.probabilities.argmax(axis=1) if len(self.probabilities) else np.zeros(0, int)

    @property
    def names(self) -> np.ndarray:
        return np.array([self.classes[c] for c in self.codes], dtype=object)

    def top(self, k: int = TOP) -> list:
        """Per event, the k most likely (name, probability), best first."""
        order = np.argsort(-self.probabilities, axis=1)[:, :k]
        return [[(self.classes[c], float(p[c])) for c in row] for row, p in zip(order, self.probabilities)]

    def columns(self) -> dict:
        """The output layer's fields (``lon``/``lat`` give the point)."""
        confidence = self.probabilities.max(axis=1) if len(self.probabilities) else np.zeros(0)
        return {"class": self.names, "code": self.codes.astype(np.int64), "confidence": confidence,
                "start_s": self.start_s, "end_s": self.end_s, "duration_s": self.end_s - self.start_s,
                "host_time_ns": self.host_time_ns.astype(np.int64),
                "top5": np.array(["; ".join(f"{n}:{p:.3f}" for n, p in row) for row in self.top()], dtype=object),
                "geotag": self.geotag.astype(object), "source": np.full(len(self.start_s), self.source, dtype=object),
                "lon": self.lon, "lat": self.lat}

    def session_columns(self) -> dict:
        """The session's ``audio_events`` layer (session.AUDIO_EVENT_FIELDS)."""
        cols = self.columns()
        return {k: cols[k] for k in S.AUDIO_EVENT_FIELDS}


@dataclass
class FoundEvents:
    onsets_s: np.ndarray
    ends_s: np.ndarray
    probabilities: np.ndarray
    loudness_db: np.ndarray       # the track's mean log-mel level every LOUDNESS_STEP_S (for the report)


LOUDNESS_STEP_S = 0.1


def find_events(samples, rate: int, classifier: AudioEventClassifier, settings: OnsetSettings = OnsetSettings(),
                progress=SILENT) -> FoundEvents:
    """Onsets and ends (s on the track) of the events, and their class probabilities."""
    spec = LogMelSpec()
    mel_db = log_mel(samples, rate, spec, progress=progress.sub(0.0, 0.5))
    segments = detect_segments(mel_db, spec.hop_s, settings, progress=progress)
    onsets = np.array([s.onset_frame for s in segments], float) * spec.hop_s
    ends = np.array([s.end_frame for s in segments], float) * spec.hop_s
    progress(0.6, f"{len(segments)} events found, classifying")
    same = classifier.kind == "log_mel" and classifier.spec == spec
    probabilities = classifier.classify(samples, rate, onsets, mel_db=mel_db if same else None,
                                        progress=progress.sub(0.6, 0.95))
    step = max(1, int(round(LOUDNESS_STEP_S / spec.hop_s)))
    loudness = mel_db.mean(axis=0)[: mel_db.shape[1] // step * step].reshape(-1, step).mean(axis=1)
    return FoundEvents(onsets, ends, probabilities, loudness)


def session_track(session_path) -> AudioTrack:
    """The recorder's WAV of a session and the host time of its sample 0."""
    info = S.read_info(session_path)
    audio = info.get("audio") or {}
    if "recorder" not in audio:
        raise UserError(f"The session {session_path} has no audio track; import a recording with an "
                        "audio/ folder, or give a WAV file and a TRAJECTORY.")
    if "host_time_ns" not in audio:
        raise UserError(f"The session's audio track has no host time (audio/index.csv); give the WAV "
                        "file with its start time and a TRAJECTORY instead.")
    path = Path(audio["recorder"])
    if not path.is_absolute():
        path = Path(info.get("recording", "")) / path
    wav = read_wav(path)
    start_ns = int(audio["host_time_ns"]) - int(round(int(audio.get("sample", 0)) / wav.rate * NS))
    return AudioTrack(str(path), wav.samples, wav.rate, start_ns)


def utc_ns(text: str) -> int:
    """An ISO 8601 time (UTC when it names no zone) as integer ns."""
    from datetime import datetime, timezone
    try:
        moment = datetime.fromisoformat(text.strip().replace("Z", "+00:00"))
    except ValueError as err:
        raise UserError(f"WAV_START {text!r} is not an ISO 8601 time such as 2024-09-22T11:00:00Z.") from err
    if moment.tzinfo is None:
        moment = moment.replace(tzinfo=timezone.utc)
    whole = int(moment.timestamp())
    return whole * NS + moment.microsecond * 1000


def read_trajectory(path) -> dict:
    """host_time_ns, lat, lon of a session's trajectory or a GPX track."""
    path = Path(path)
    if path.suffix.lower() == ".gpx":
        from ..io.gpx import read_gpx
        track = read_gpx(path).track
        ok = track.valid if track.valid is not None else np.ones(len(track.lat), bool)
        return {"host_time_ns": track.host_time_ns[ok], "lat": track.lat[ok], "lon": track.lon[ok]}
    traj = S.read_layer(path, S.TRAJECTORY)
    return {k: traj[k] for k in ("host_time_ns", "lat", "lon")}


def detect_audio_events(*, session=None, wav=None, trajectory=None, wav_start_ns=None, model=None,
                        output=None, update_session=True, settings: OnsetSettings = OnsetSettings(),
                        max_track_gap_s: float = 5.0, progress=SILENT) -> AudioEvents:
    """Detect, classify and geotag the sound events of a session's recorder
    track (``session``) or of ``wav`` on ``trajectory`` (a session GeoPackage
    or GPX; ``wav_start_ns``: host/UTC ns of the WAV's first sample, default
    the trajectory's first fix). Writes ``output`` (a GeoPackage point layer)
    and, for a session, its ``audio_events`` layer."""
    if (session is None) == (wav is None):
        raise UserError("Give either a session or a WAV file (with a TRAJECTORY).")
    if output is not None and not str(output).lower().endswith(".gpkg"):
        raise UserError(f"OUTPUT must be a GeoPackage (.gpkg), not {Path(output).name}.")
    classifier = AudioEventClassifier(model)
    progress(0.02, "reading the audio")
    if session is not None:
        track = session_track(session)
        traj = read_trajectory(session)
    else:
        if trajectory is None:
            raise UserError("A WAV file needs a TRAJECTORY (a session GeoPackage or a GPX track) to be geotagged.")
        traj = read_trajectory(trajectory)
        if wav_start_ns is None:
            if len(traj["host_time_ns"]) == 0:
                raise UserError(f"The trajectory {trajectory} has no fix to start the WAV at; give its start time.")
            wav_start_ns = int(np.min(traj["host_time_ns"]))
        audio = read_wav(wav)
        track = AudioTrack(str(wav), audio.samples, audio.rate, int(wav_start_ns))
    found = find_events(track.samples, track.rate, classifier, settings, progress.sub(0.05, 0.85))
    host = track.start_ns + np.round(found.onsets_s * NS).astype(np.int64)
    lat, lon, flag = geotag(traj["host_time_ns"], traj["lat"], traj["lon"], host, max_gap_s=max_track_gap_s)
    events = AudioEvents(start_s=found.onsets_s, end_s=found.ends_s, host_time_ns=host,
                         probabilities=found.probabilities, classes=classifier.classes, lat=lat, lon=lon,
                         geotag=flag, source=Path(track.path).name, model=classifier.model.path.name,
                         duration_s=track.duration_s, loudness_db=found.loudness_db)
    untagged = int(np.sum(flag != "interpolated"))
    events.log.append(f"{len(found.onsets_s)} events in {track.duration_s:.1f} s of audio ({classifier.model.path.name})"
                      + (f"; {untagged} not on the trajectory" if untagged else ""))
    progress(0.9, "writing the events")
    if output is not None:
        write_events(output, events)
    if session is not None and update_session:
        cols = events.session_columns()
        S.update_session(session, replace_layers={S.AUDIO_EVENTS: (cols, (events.lon, events.lat))})
    progress(1.0, "audio events done")
    return events


def write_events(path, events: AudioEvents) -> str:
    """The events as a point layer ``audio_events`` (EPSG:4326) of a new GeoPackage."""
    ogr, _ = ogr_modules()
    cols = events.columns()
    lonlat = (cols.pop("lon"), cols.pop("lat"))
    with atomic_gpkg(path) as tmp:
        ds = ogr.GetDriverByName("GPKG").CreateDataSource(str(tmp))
        try:
            write_columns(ds, S.AUDIO_EVENTS, cols, lonlat)
        finally:
            ds = None
    return str(path)


def summary(events: AudioEvents) -> dict:
    """Counts per class, for logs and reports."""
    names, counts = np.unique(events.names.astype(str), return_counts=True) if len(events.start_s) else ([], [])
    return {"events": int(len(events.start_s)), "duration_s": events.duration_s, "model": events.model,
            "per_class": {str(n): int(c) for n, c in zip(names, counts)},
            "events_per_minute": 60.0 * len(events.start_s) / max(events.duration_s, 1e-9),
            "classes": list(events.classes)}
