"""Candidate evaluation: partial PPO training, a parallel pool, and the SQLite archive that caches it."""

from robonet.evaluation.archive import DesignArchive
from robonet.evaluation.pool import BACKENDS, EvaluationPool, PoolStats
from robonet.evaluation.ppo import PPOConfig, PPOEvaluator, baseline_figures, policy_from_state
from robonet.evaluation.result import EvaluationResult, EvaluationTimeout, check_deadline, evaluation_deadline

__all__ = ["BACKENDS", "DesignArchive", "EvaluationPool", "EvaluationResult", "EvaluationTimeout", "PPOConfig",
           "PPOEvaluator", "PoolStats", "baseline_figures", "check_deadline", "evaluation_deadline",
           "policy_from_state"]
