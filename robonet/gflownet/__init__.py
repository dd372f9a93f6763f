"""The design generator: a graph policy trained with a GFlowNet objective (TB, SubTB or DB)."""

from robonet.gflownet.config import GeneratorConfig
from robonet.gflownet.loss import DetailedBalanceLoss, SubTrajectoryBalanceLoss, TrajectoryBalanceLoss
from robonet.gflownet.policy import ExplorationHead, FactorisedCategorical, GraphPolicy, make_actor
from robonet.gflownet.run import GFlowNetRun, RewardFunctionRun
from robonet.gflownet.sampling import DesignSampler, RandomSearch
from robonet.gflownet.trainer import GFlowNetTrainer

__all__ = ["DetailedBalanceLoss", "ExplorationHead", "FactorisedCategorical", "GFlowNetRun", "GFlowNetTrainer",
           "DesignSampler", "GeneratorConfig", "GraphPolicy", "RandomSearch", "RewardFunctionRun", "SubTrajectoryBalanceLoss", "TrajectoryBalanceLoss",
           "make_actor"]
