"""Grasp proposers without learning, to compare S4G against."""

from s4g_drake.baselines.antipodal import AntipodalSampler

__all__ = ["AntipodalSampler"]
