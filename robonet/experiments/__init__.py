"""Experiments built from the components: RoboNet's Algorithm 1 (:mod:`~robonet.experiments.codesign`),
the recipe that wires it from a config (:mod:`~robonet.experiments.recipe`) and the paper's toy
experiment (:mod:`~robonet.experiments.toy`)."""
