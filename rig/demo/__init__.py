"""The embedded simulated rig of ``rig demo`` (``sim-rig.toml``)."""
