"""What every layer shares, and nothing of robonet above it.

- :mod:`~robonet.core.validate`: the value predicates every config and constructor checks with;
- :mod:`~robonet.core.registry`: the named-component registries (terrains, rewards, budget rules);
- :mod:`~robonet.core.plugins`: a user's own components imported into every command and worker;
- :mod:`~robonet.core.config`: the one configuration mechanism (bounded fields, recipes, profiles, ``--set``);
- :mod:`~robonet.core.stats`: mean ± s.e., Spearman's ρ and Welch's test, for reports and studies;
- :mod:`~robonet.core.plotting`: matplotlib without a screen.
"""
