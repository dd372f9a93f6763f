"""Candidate evaluation: partial PPO training, a parallel pool, and the SQLite archive that caches it."""

from robonet.evaluation.archive import ArchiveError, DesignArchive
from robonet.evaluation.baselines import baseline_figures
from robonet.evaluation.networks import load_policy, policy_from_state, save_policy
from robonet.evaluation.pool import BACKENDS, CACHE_MODES, EvaluationPool, PoolStats
from robonet.evaluation.ppo import PPOConfig, PPOEvaluator
from robonet.evaluation.result import EvaluationResult, EvaluationTimeout, check_deadline, evaluation_deadline
from robonet.evaluation.shared_policy import SharedPolicy, SharedPolicyConfig, SharedPolicyEvaluator

__all__ = ["ArchiveError", "BACKENDS", "CACHE_MODES", "DesignArchive", "EvaluationPool", "EvaluationResult",
           "EvaluationTimeout", "PPOConfig", "PPOEvaluator", "PoolStats", "SharedPolicy", "SharedPolicyConfig",
           "SharedPolicyEvaluator", "baseline_figures", "check_deadline", "evaluation_deadline", "load_policy",
           "policy_from_state", "save_policy"]
