"""Sensor drivers, by the ``type`` of a configuration's sensor entry."""
from .audio import WavDriver
from .base import ConfigError, Driver, DriverContext
from .ouster import OusterDriver
from .ublox import UbloxDriver
from .uvc import UvcCameraDriver
from .witmotion import WitMotionDriver

DRIVERS = {d.TYPE: d for d in (UbloxDriver, WitMotionDriver, OusterDriver, UvcCameraDriver,
                               WavDriver)}

__all__ = ["DRIVERS", "ConfigError", "Driver", "DriverContext"]
