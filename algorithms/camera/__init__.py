"""Street cameras below both street2sat and street2gis: pinhole geometry and
the ground projection (``projection``), depth from mono/stereo/LiDAR
(``depth``), and the one image reader (``images``)."""
