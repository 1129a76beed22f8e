"""Device layer: camera and head interfaces, V4L2, Dynamixel, recordings, the URL registry.

Also the bottom of the project: the exception tree (`drivers.errors`), validators for data at the
API edge (`drivers.validate`) and atomic file writing (`drivers.files`) live here so that every
layer above can use them without importing upwards.
"""
