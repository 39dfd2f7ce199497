"""Onboard crater detection in lidar scans and stereo pairs (rover frame), blind or guided by the catalog."""
from onboard.detect.cloud import CloudDetectorConfig
from onboard.detect.lidar import LidarDetectorConfig, detect_lidar
from onboard.detect.prior_guided import CatalogPrior, FieldOfView, PriorGuidedConfig
from onboard.detect.stereo import StereoCalibration, StereoDetectorConfig, detect_stereo, stereo_cloud
from onboard.detect.types import CraterDetections

__all__ = ["CatalogPrior", "CloudDetectorConfig", "CraterDetections", "FieldOfView", "LidarDetectorConfig",
           "PriorGuidedConfig", "StereoCalibration", "StereoDetectorConfig", "detect_lidar", "detect_stereo",
           "stereo_cloud"]
