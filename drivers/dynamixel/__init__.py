"""Dynamixel X-series servos over Protocol 2.0 (``dynamixel_sdk``): bus, control tables, heads.

``drivers.registry.open_device("buses", "dxl:///dev/ttyUSB0?baud=1000000")`` -> DxlBus;
``drivers.dynamixel.head.PanTiltHead(bus, head_config)`` moves a pan-tilt head.
"""
