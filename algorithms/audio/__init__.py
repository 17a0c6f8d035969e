"""Urban sound events from a recording's audio (issue 18): onsets on log-mel
energy, a classifier through the ONNX runner, each event geotagged on the
trajectory through the recorder's host clock."""
