"""Multi-UAV inspection planning for 3D structures.

A pure library (numpy, scipy, trimesh, open3d): structures and landmarks, perception
models, the thesis' planners (inspection, coverage, circumnavigation, ...), trajectories
and mission export. The web stack lives in :mod:`app` and is never imported from here.
"""

__version__ = "0.1.0"
