"""Tests of the mock backend: simulators, plant, transports and the assembled rig."""
