"""The baselines S4G is compared with: antipodal sampling, and GPD / PointNetGPD classifiers on Darboux candidates."""

from s4g_drake.grasping.baselines.antipodal import AntipodalSampler
from s4g_drake.grasping.baselines.gpd import GPDGrasper
from s4g_drake.grasping.baselines.pointnet_gpd import PointNetGPDGrasper

__all__ = ["AntipodalSampler", "GPDGrasper", "PointNetGPDGrasper"]
