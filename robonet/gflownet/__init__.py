"""The design generator: a graph policy trained with Trajectory Balance."""

from robonet.gflownet.loss import TrajectoryBalanceLoss
from robonet.gflownet.policy import ExplorationHead, FactorisedCategorical, GraphPolicy, make_actor
from robonet.gflownet.trainer import GFlowNetTrainer

__all__ = ["ExplorationHead", "FactorisedCategorical", "GFlowNetTrainer", "GraphPolicy", "TrajectoryBalanceLoss",
           "make_actor"]
