"""occdata: a dataset engine for monocular 3D object detection with occupancy learning."""

__version__ = "0.1.0"
