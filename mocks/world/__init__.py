"""The simulated world: scenes with ground truth, rendered through OpenCV's camera model.

``sim://SCENE#cam0`` cameras (:mod:`mocks.world.device`) and ``world://SCENE`` simulators
(:mod:`mocks.world.simulator`) are reached through the driver registry; see docs/world.md.
"""
