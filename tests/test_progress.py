"""RunProgress: the plan line, the wall-time estimate from measured throughput, and the bar text of a batch."""

from robonet.evaluation import EvaluationResult
from robonet.evaluation.pool import BatchProgress
from robonet.rundir.progress import RunProgress, duration


def _result(steps, wall_s, cached=False):
    return EvaluationResult("k", "{}", "flat", steps, 0, timesteps_spent=steps, wall_s=wall_s, cached=cached)


def test_plan_estimate_and_bar_follow_the_measured_throughput():
    lines = []
    progress = RunProgress(iterations=400, batch_size=64, min_budget=150_000, max_budget=450_000,
                           final_budget=5_000_000, top_k=3, workers=2, write=lines.append)
    plan = progress.plan_line()
    assert "400 iterations x 64 candidates, 150k-450k timesteps each: 3.84G-11.5G candidate timesteps" in plan
    assert "final 3 x 5M = 15M" in plan and "2 workers" in plan
    batch = BatchProgress(jobs=64, timesteps=64 * 200_000)
    assert progress(batch) == "evals 0/64, 0/12.8M steps" and not lines   # nothing measured yet: no ETA
    batch.done, batch.timesteps_done, batch.last = 1, 200_000, _result(200_000, 100.0)   # 2,000 timesteps/s
    text = progress(batch)
    assert progress.rate == 2000.0
    # the batch's rest on 2 workers: 12.6M / 4,000 per s; then 399 batches of 12.8M; then 2 rounds of 5M.
    left = 12_600_000 / 4000 + 399 * 12_800_000 / 4000 + 2 * 5_000_000 / 2000
    assert progress.run_seconds_left(batch) == left
    assert text == f"evals 1/64, 200k/12.8M steps, iteration ETA {duration(12_600_000 / 4000)}, run ETA {duration(left)}"
    assert len(lines) == 1 and "2,000 timesteps/s per worker" in lines[0] and f"about {duration(left)}" in lines[0]
    assert duration(left) == "356.9 h"                      # the 200-hour run nobody should start by mistake
    batch.done, batch.last = 2, _result(200_000, 100.0, cached=True)   # a cached result measures nothing
    progress(batch)
    assert progress.rate == 2000.0 and len(lines) == 1      # the estimate is printed once


def test_a_resumed_run_plans_only_what_is_left():
    progress = RunProgress(iterations=10, batch_size=4, min_budget=100, max_budget=None, final_budget=0,
                           top_k=3, workers=1, done=7)
    assert progress.plan_line().startswith("plan: 3 iterations x 4 candidates, 100-? timesteps each: 1.2k-?")
    assert "final" not in progress.plan_line() and "1 worker;" in progress.plan_line()
