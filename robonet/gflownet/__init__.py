"""The design generator: a graph policy trained with Trajectory Balance."""

from robonet.gflownet.config import GeneratorConfig
from robonet.gflownet.loss import TrajectoryBalanceLoss
from robonet.gflownet.policy import ExplorationHead, FactorisedCategorical, GraphPolicy, make_actor
from robonet.gflownet.run import GFlowNetRun, RewardFunctionRun
from robonet.gflownet.trainer import GFlowNetTrainer

__all__ = ["ExplorationHead", "FactorisedCategorical", "GFlowNetRun", "GFlowNetTrainer", "GeneratorConfig",
           "GraphPolicy", "RewardFunctionRun", "TrajectoryBalanceLoss",
           "make_actor"]
