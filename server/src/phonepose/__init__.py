"""phonepose: a phone's pose from its own motion sensors, live in a browser."""

__version__ = "0.1.0"
