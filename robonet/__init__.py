"""robonet: sample-efficient robot co-design with GFlowNets, built from TorchRL components."""

__version__ = "0.1.0"
