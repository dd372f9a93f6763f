"""Reward components as composable TorchRL transforms, budget rules and the β schedule.

A co-design iteration turns evaluation results (one row per terminal design) into log-rewards::

    Compose(RateReward(full_budget=K), CostPenalty(w, rule), LogReward(), RewardExponent(schedule))(batch)

Every component is also registered by name (:func:`make_reward`) for recipes.
"""

from robonet.rewards.base import RewardTransform
from robonet.rewards.budget import BudgetRule, CostCodedBudget, FixedBudget, PerNodeBudget, design_cost
from robonet.rewards.cost import CostPenalty
from robonet.rewards.log_reward import LogReward
from robonet.rewards.rate import RateReward
from robonet.rewards.registry import available_rewards, compose_rewards, make_reward, register_reward
from robonet.rewards.schedule import BetaSchedule, RewardExponent, ScheduledTemperature, make_temperature

__all__ = [
    "BetaSchedule",
    "BudgetRule",
    "CostCodedBudget",
    "CostPenalty",
    "FixedBudget",
    "LogReward",
    "PerNodeBudget",
    "RateReward",
    "RewardExponent",
    "RewardTransform",
    "ScheduledTemperature",
    "available_rewards",
    "compose_rewards",
    "design_cost",
    "make_reward",
    "make_temperature",
    "register_reward",
]
