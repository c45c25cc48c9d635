"""cmg-rig: run the DSR/SW control moment gyroscope experiments on a hardware-in-the-loop rig."""

__version__ = "0.1.0"
