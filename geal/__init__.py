"""geal: a re-implementation of GEAL (CVPR 2025), generalizable 3D affordance learning."""
__version__ = "0.1.0"
