"""firmware_py: sensorless hand-guiding of DC-servo robot joints over CAN."""

__version__ = "0.1.0"
