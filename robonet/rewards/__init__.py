"""Reward components as composable TorchRL transforms, budget rules and the β schedule.

A co-design iteration turns evaluation results (one row per terminal design) into log-rewards::

    Compose(RateReward(full_budget=K), CostPenalty(w, rule), LogReward(), RewardExponent(schedule))(batch)

Reward transforms are registered by name (:func:`make_reward`), budget rules in their own
registry (:func:`make_budget`), for recipes.
"""

from robonet.rewards.base import RewardTransform, input_key, output_key, result_dtype
from robonet.rewards.budget import (
    BUDGETS,
    BudgetRule,
    CostCodedBudget,
    FixedBudget,
    PerNodeBudget,
    available_budgets,
    design_cost,
    make_budget,
    register_budget,
)
from robonet.rewards.cost import CostPenalty
from robonet.rewards.log_reward import LogReward
from robonet.rewards.rate import RateReward
from robonet.rewards.registry import REWARDS, available_rewards, compose_rewards, make_reward, register_reward
from robonet.rewards.schedule import BetaSchedule, RewardExponent, ScheduledTemperature, make_temperature

__all__ = [
    "BUDGETS",
    "REWARDS",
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
    "available_budgets",
    "available_rewards",
    "compose_rewards",
    "design_cost",
    "input_key",
    "make_budget",
    "make_reward",
    "make_temperature",
    "output_key",
    "register_budget",
    "register_reward",
    "result_dtype",
]
