"""The S4G grasp network (paper Sec. 5): PointNet++ ops, the model, its loss and its configs."""

from s4g_drake.network.config import (
    LossConfig,
    NetworkConfig,
    load_network_config,
    validate_network_config,
)
from s4g_drake.network.losses import (
    LossTerms,
    s4g_loss,
    symmetric_rotation_error_deg,
    symmetric_rotation_loss,
)
from s4g_drake.network.model import S4GNet, S4GOutput
from s4g_drake.network.ops import (
    ball_query,
    blend,
    farthest_point_sample,
    gather,
    three_nn,
    three_nn_weights,
)

__all__ = [
    "LossConfig",
    "LossTerms",
    "NetworkConfig",
    "S4GNet",
    "S4GOutput",
    "ball_query",
    "blend",
    "farthest_point_sample",
    "gather",
    "load_network_config",
    "s4g_loss",
    "symmetric_rotation_error_deg",
    "symmetric_rotation_loss",
    "three_nn",
    "three_nn_weights",
    "validate_network_config",
]
