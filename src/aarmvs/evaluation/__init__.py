"""Evaluation: depth-map metrics, point-cloud accuracy/completeness and F-score, the DTU and Tanks and
Temples protocols, and reports (JSON, CSV, PNG plots, error-coloured PLY).

The names below are the public API; import them from here or from their modules. Nothing heavy is
imported at package import (matplotlib only when a figure is drawn).
"""

from aarmvs.evaluation.depth import DepthMetrics, DepthOptions, depth_metrics, evaluate_depth_maps
from aarmvs.evaluation.dtu import DtuOptions, evaluate_dtu, load_observation_mask, load_plane
from aarmvs.evaluation.pointcloud import (
    accuracy_completeness,
    nearest_distances,
    precision_recall_fscore,
    thin_points,
    voxel_downsample,
)
from aarmvs.evaluation.report import (
    PointCloudOptions,
    ReportOptions,
    evaluate_depth,
    evaluate_point_cloud,
    evaluate_reconstruction,
)
from aarmvs.evaluation.tanks import SCENE_TAU, CropVolume, TanksOptions, evaluate_tanks

__all__ = [
    "CropVolume", "DepthMetrics", "DepthOptions", "DtuOptions", "PointCloudOptions", "ReportOptions",
    "SCENE_TAU", "TanksOptions", "accuracy_completeness", "depth_metrics", "evaluate_depth",
    "evaluate_depth_maps", "evaluate_dtu", "evaluate_point_cloud", "evaluate_reconstruction",
    "evaluate_tanks", "load_observation_mask", "load_plane", "nearest_distances",
    "precision_recall_fscore", "thin_points", "voxel_downsample",
]  # fmt: skip
