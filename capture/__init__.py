"""Street2GIS capture: sensor drivers and the recorder that writes a
recording folder (docs/recording-format.md, docs/capture.md), plus simulated
devices to try and test it without hardware. Never imports qgis.

    from street2gis.capture import record
    record("capture/example_sim_config.json", "/tmp/rec", duration_s=10)
"""


def record(config, output, duration_s=0.0, progress=None, **kwargs):
    """Record *config* (path or dict) into the folder *output* for
    *duration_s* seconds (0: until stopped); see recorder.record."""
    from .recorder import record as _record
    return _record(config, output, duration_s, progress=progress, **kwargs)
