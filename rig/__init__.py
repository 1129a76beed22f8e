"""The rig: configuration, the pipeline, coverage planning, commanding heads, CLI, visualisation."""

__version__ = "0.1.0"
