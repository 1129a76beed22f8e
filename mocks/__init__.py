"""Mocks: simulated servo bus, replay cameras, simulated world.

They implement the driver interfaces and are reached through the driver registry by URL
(``dxlsim://``, ``replay://``, ``sim://``), never imported by name outside ``mocks`` and ``tests``.
"""
