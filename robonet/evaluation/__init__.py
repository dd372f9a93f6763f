"""Candidate evaluation: partial PPO training, a parallel pool, and the SQLite archive that caches it.

The names below load on first use (:mod:`robonet.core.lazy`): reading an archive imports no torch.
"""

from robonet.core.lazy import lazy_exports

__getattr__, __dir__, __all__ = lazy_exports(__name__, {
    **dict.fromkeys(["ArchiveError", "DesignArchive"], "archive"),
    "baseline_figures": "baselines",
    **dict.fromkeys(["load_policy", "policy_from_state", "save_policy"], "networks"),
    **dict.fromkeys(["BACKENDS", "CACHE_MODES", "EvaluationPool", "FollowUp", "PoolStats"], "pool"),
    **dict.fromkeys(["PPOConfig", "PPOEvaluator"], "ppo"),
    **dict.fromkeys(["EvaluationResult", "EvaluationTimeout", "check_deadline", "evaluation_deadline"], "result"),
    **dict.fromkeys(["SharedPolicy", "SharedPolicyConfig", "SharedPolicyEvaluator"], "shared_policy"),
})
