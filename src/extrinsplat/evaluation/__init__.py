"""Evaluation protocols: LERF-OVS (OpenGaussian and LangSplat variants) and ScanNet.

from extrinsplat.evaluation import lerf, scannet
result = lerf.evaluate_lerf(g, cameras_by_frame, lerf.load_lerf_annotations(folder), select)
"""

from extrinsplat.evaluation import lerf, scannet

__all__ = ["lerf", "scannet"]
