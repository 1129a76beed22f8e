"""A simulated Dynamixel X-series bus speaking Protocol 2.0 bytes (e-manual), for CI.

``dxlsim://?ids=1,2,3,4&model=xl430&name=demo&speed=10`` opens a
:class:`~drivers.dynamixel.bus.DxlBus` over an in-process simulated port; ``rig sim-bus``
serves the same bus on a pseudo-terminal.
``mocks.dxlsim.registry.get_bus(name)`` gives the simulated servos (for the simulated world).
"""
