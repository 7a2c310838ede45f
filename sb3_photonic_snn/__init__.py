"""Stable-Baselines3 extension for photonic spiking reinforcement learning."""

from sb3_photonic_snn.policies import SpikingActor, SpikingMlpPolicy, SpikingTD3Policy
from sb3_photonic_snn.snn import LIF, LIFConfig
from sb3_photonic_snn.td3 import PhotonicSNNTD3

__all__ = ["LIF", "LIFConfig", "PhotonicSNNTD3", "SpikingActor", "SpikingMlpPolicy", "SpikingTD3Policy"]
__version__ = "0.1.0"
